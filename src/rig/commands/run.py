"""`rig run`: one experiment through the host stack, its summary printed as a table.

The work is rig.host.run.run_experiment; this module only parses, prints the summary and chooses
the exit status (README, "Exit status"). Its imports are deferred to the handler, so that the
`rig` command registers it without loading the host.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rig.commands import CLI, EXIT_INTERNAL, EXIT_OK, EXIT_STOPPED
from rig.schema import argument

if TYPE_CHECKING:
    from rig.host.summary import RunSummary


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
    from rig.host.summary import RunSummary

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
    summary = RunSummary.from_dict(run_experiment(request))
    _print_summary(summary, args.quiet)
    if summary.exception:  # stopped safely, but on a bug: say so as the last resort does
        saved = summary.traceback_file or "the traceback could not be saved"
        print(f"rig: internal error: {summary.exception} (traceback saved in {saved}); "
              f"the run stopped safely", file=sys.stderr)
        return EXIT_INTERNAL
    return EXIT_OK if summary.completed else EXIT_STOPPED


def _print_summary(summary: RunSummary, quiet: bool) -> None:
    if quiet:
        return
    from rich.console import Console
    from rich.table import Table

    from rig.host import summary as typed

    m = summary.metrics or typed.Metrics()
    timing = summary.timing or typed.Timing()
    lat = timing.lateness_us or typed.Percentiles()
    comp = timing.compute_us or typed.Percentiles()
    saturation = (summary.saturation or typed.Saturation()).fraction or 0
    recording = summary.recording or typed.Recording()
    safety = summary.safety or typed.Safety()
    table = Table(title=f"rig run: {summary.experiment} / {summary.controller}",
                  show_header=False)
    rows = [
        ("exit", str(summary.exit)),
        ("mode / bus", f"{summary.mode} on {summary.bus}"),
        ("plant / model", f"{summary.plant or 'another node'} / {summary.model}"),
        ("cycles", f"{summary.cycles} ({summary.duration_s} s)"),
        ("M_e / μ_e / σ_e", "{} / {} / {} mm".format(*(
            _fmt(v) for v in (m.m_e_mm, m.mu_e_mm, m.sigma_e_mm)))),
        ("saturation", f"{100 * saturation:.2f} %"),
        ("oscillation peak", f"{_fmt(_mm(safety.oscillation_peak_m))} mm rms"),
        ("lateness p50/p99/max", "{} / {} / {} µs".format(*(
            _fmt(v) for v in (lat.p50, lat.p99, lat.max)))),
        ("compute p50/p99/max", "{} / {} / {} µs".format(*(
            _fmt(v) for v in (comp.p50, comp.p99, comp.max)))),
        ("deadline misses", f"{timing.deadline_misses} (longest streak "
                            f"{timing.longest_miss_streak})"),
        ("feedback missing", str(timing.feedback_missing)),
        ("recorded cycles", str(recording.cycles_recorded)),
        ("run folder", summary.run_dir or ""),
        *(("near miss", text) for text in safety.near_misses or ()),
    ]
    for key, value in rows:
        table.add_row(key, value)
    Console(stderr=True).print(table)


def _mm(metres: float | None) -> float | None:
    return None if metres is None else metres * 1e3


def _fmt(value: object) -> str:
    return f"{value:.3f}" if isinstance(value, (int, float)) else "–"
