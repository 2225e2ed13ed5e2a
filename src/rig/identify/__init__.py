"""System identification through the normal stack: `rig identify`.

An excitation experiment (a conservative position loop plus a designed perturbation on its
valve voltage) runs as an ordinary `rig run`; the plant parameters are then fitted to its
recording by output-error least squares on the project's own plant model. `simulate` is the
model driven by a recorded command sequence, importable for other tools (rig tune, margins).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rig.identify.simulate import simulate
from rig.schema import argument, positive, register, section

__all__ = ["register", "simulate"]


def _cmd_identify(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from rig.identify.command import PLANT_FILE, Options, identify
    from rig.identify.fit import BY_NAME
    from rig.identify.runner import IdentifyError

    opts = Options(experiment=args.experiment, rig=args.rig,
                   out=Path(args.out) if args.out else None, lockstep=args.lockstep,
                   dashboard=not args.no_dashboard, quiet=args.quiet,
                   unknown_mass=args.unknown_mass, mass=args.mass, prior=args.prior,
                   from_run=Path(args.from_run) if args.from_run else None)
    try:
        result, out = identify(opts)
    except IdentifyError as exc:  # the run went wrong, the input was fine: exit 1, not 2
        print(f"rig: error: {exc}", file=sys.stderr)
        return 1
    if result.failure:  # one line, unwrapped, on stderr, whatever else is printed
        print(f"rig identify: nothing identified: {result.failure}", file=sys.stderr)
    if args.quiet:
        return 1 if result.failure else 0
    table = Table(title=f"rig identify: {out}")
    for column in ("parameter", "estimate", "± SE", "identified"):
        table.add_column(column)
    for e in result.estimates:
        p = BY_NAME[e.name]
        table.add_row(f"{p.label} ({e.name})", f"{e.value:.5g} {p.unit}", f"{e.se:.2g}",
                      "yes" if e.identified else
                      "[bold red]no[/]" + ("" if result.failure else f": {e.reason}"))
    console = Console()
    console.print(table)
    held = ", ".join(f"{c} {100 * v:.2f} %" for c, v in result.nrmse_validation.items())
    console.print(f"held-out NRMSE: {held}")
    if result.failure:  # a check failed: no plant (the fit's values are in identify.json)
        console.print(f"wrote {out / 'identify.md'} and identify.json; no {PLANT_FILE}: "
                      "nothing was identified", highlight=False)
        return 1
    console.print(f"wrote {out / PLANT_FILE} and {out / 'identify.md'}", highlight=False)
    return 0


CLI = register("cli.identify", section(
    positive("mass", "kg", 1e5, "rig identify --mass: the known moving mass"),
))


def add_subparser(subparsers) -> None:
    """Add `identify` to the `rig` command's subparsers."""
    p = subparsers.add_parser(
        "identify", help="identify the plant: an excitation run, then a fit of its recording")
    p.add_argument("experiment", nargs="?",
                   help="identification experiment TOML (default: hil/experiments/identify.toml)")
    p.add_argument("--rig", help="rig profile TOML (default: the embedded simulated rig)")
    p.add_argument("--out", help="run folder (default: runs/<time>-identify-<controller>)")
    p.add_argument("--lockstep", action="store_true",
                   help="simulated rig only: advance the plant one period per cycle")
    p.add_argument("--no-dashboard", action="store_true", help="no live terminal view")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.add_argument("--unknown-mass", action="store_true",
                   help="fit the moving mass too (the load is not known)")
    p.add_argument("--mass", type=argument(CLI["mass"]), metavar="KG",
                   help="the known moving mass [kg] (default: the prior plant's)")
    p.add_argument("--prior", metavar="PLANT",
                   help="plant with the known geometry and the starting values (default: the "
                        "experiment's identify.prior, else the rig's [model] plant)")
    p.add_argument("--from-run", metavar="RUN_DIR",
                   help="fit this earlier identification run's recording instead of running")
    p.set_defaults(func=_cmd_identify)
