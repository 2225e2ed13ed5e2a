"""`rig run`: one experiment through the host stack, its summary printed as a table.

The work is rig.host.run.run_experiment; this module only parses, prints the summary and chooses
the exit status (README, "Exit status"). Its imports are deferred to the handler, so that the
`rig` command registers it without loading the host.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rig.commands import CLI, EXIT_INTERNAL, EXIT_OK, EXIT_STOPPED
from rig.schema import argument


def add_subparser(subparsers) -> None:
    """Add `rig run` to the `rig` command's subparsers."""
    run = subparsers.add_parser(
        "run", help="run an experiment (default: the paper's sine, ABSMC, simulated rig)"
    )
    run.add_argument("experiment", nargs="?",
                     help="experiment TOML, or the name of a shipped one such as sine or step "
                          "(default: sine)")
    run.add_argument("--rig", help="rig profile TOML (default: the embedded simulated rig)")
    run.add_argument("--calibration", metavar="FILE",
                     help="calibration file instead of the profile's [calibration] file")
    run.add_argument("--controller", choices=("absmc", "smc", "pid"))
    run.add_argument("--duration", type=argument(CLI["duration"]),
                     help="seconds (overrides the experiment)")
    run.add_argument("--lockstep", action="store_true",
                     help="advance the emulated plant one period per cycle, as fast as possible")
    run.add_argument("--no-dashboard", action="store_true", help="no live terminal view")
    run.add_argument("--no-record", action="store_true", help="no recorder process")
    run.add_argument("--clear-fault", action="store_true",
                     help="clear a latched conditioner fault during pre-roll")
    run.add_argument("--out", help="run folder (default: runs/<time>-<experiment>-<controller>)")
    run.add_argument("--overwrite", action="store_true",
                     help="reuse a non-empty --out: its run files are removed first")
    run.add_argument("--quiet", action="store_true", help="print nothing but errors")
    run.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from rig.config import load_experiment, load_rig
    from rig.experiments import resolve_experiment
    from rig.host.run import RunRequest, run_experiment

    rig = load_rig(args.rig, args.calibration)
    experiment = load_experiment(resolve_experiment(args.experiment))
    interactive = sys.stdout.isatty() and sys.stdin.isatty()
    request = RunRequest(
        rig=rig, experiment=experiment, lockstep=True if args.lockstep else None,
        controller=args.controller, duration_s=args.duration,
        out_dir=Path(args.out) if args.out else None,
        dashboard=interactive and not args.no_dashboard, record=not args.no_record,
        clear_fault=args.clear_fault, quiet=args.quiet, overwrite=args.overwrite,
    )
    summary = run_experiment(request)
    _print_summary(summary, args.quiet)
    if summary.get("exception"):  # stopped safely, but on a bug: say so as the last resort does
        saved = summary.get("traceback_file") or "the traceback could not be saved"
        print(f"rig: internal error: {summary['exception']} (traceback saved in {saved}); "
              f"the run stopped safely", file=sys.stderr)
        return EXIT_INTERNAL
    return EXIT_OK if summary.get("exit") == "completed" else EXIT_STOPPED


def _print_summary(summary: dict, quiet: bool) -> None:
    if quiet:
        return
    from rich.console import Console
    from rich.table import Table

    m = summary.get("metrics") or {}
    timing = summary.get("timing") or {}
    lat = timing.get("lateness_us") or {}
    comp = timing.get("compute_us") or {}
    table = Table(title=f"rig run: {summary.get('experiment')} / {summary.get('controller')}",
                  show_header=False)
    rows = [
        ("exit", str(summary.get("exit"))),
        ("mode / bus", f"{summary.get('mode')} on {summary.get('bus')}"),
        ("plant / model", f"{summary.get('plant') or 'another node'} / {summary.get('model')}"),
        ("cycles", f"{summary.get('cycles')} ({summary.get('duration_s')} s)"),
        ("M_e / μ_e / σ_e", "{} / {} / {} mm".format(*(
            _fmt(m.get(k)) for k in ("M_e_mm", "mu_e_mm", "sigma_e_mm")))),
        ("saturation", f"{100 * (summary.get('saturation') or {}).get('fraction', 0):.2f} %"),
        ("lateness p50/p99/max", "{} / {} / {} µs".format(*(
            _fmt(lat.get(k)) for k in ("p50", "p99", "max")))),
        ("compute p50/p99/max", "{} / {} / {} µs".format(*(
            _fmt(comp.get(k)) for k in ("p50", "p99", "max")))),
        ("deadline misses", f"{timing.get('deadline_misses')} (longest streak "
                            f"{timing.get('longest_miss_streak')})"),
        ("feedback missing", str(timing.get("feedback_missing"))),
        ("recorded cycles", str((summary.get("recording") or {}).get("cycles_recorded"))),
        ("run folder", str(summary.get("run_dir", ""))),
    ]
    for key, value in rows:
        table.add_row(key, value)
    Console(stderr=True).print(table)


def _fmt(value: object) -> str:
    return f"{value:.3f}" if isinstance(value, (int, float)) else "–"
