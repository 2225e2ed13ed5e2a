"""The `rig` command: one entry point, one line per error, never a traceback for bad input."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from rig import __version__
from rig.errors import RigError

EXIT_OK = 0
EXIT_STOPPED = 1
EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line: `rig: error: <reason>`."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number of seconds")
    return value


def _cmd_run(args: argparse.Namespace) -> int:
    from rig.config import load_experiment, load_rig
    from rig.run import RunRequest, run_experiment

    rig = load_rig(args.rig)
    experiment = load_experiment(args.experiment)
    interactive = sys.stdout.isatty() and sys.stdin.isatty()
    request = RunRequest(
        rig=rig, experiment=experiment, lockstep=True if args.lockstep else None,
        controller=args.controller, duration_s=args.duration,
        out_dir=Path(args.out) if args.out else None,
        dashboard=interactive and not args.no_dashboard, record=not args.no_record,
        clear_fault=args.clear_fault, quiet=args.quiet,
    )
    summary = run_experiment(request)
    _print_summary(summary, args.quiet)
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
        ("plant / model", f"{summary.get('plant')} / {summary.get('model')}"),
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


def _cmd_replay(args: argparse.Namespace) -> int:
    from rig.config import load_rig
    from rig.replay_cli import replay_run

    rig = load_rig(args.rig) if args.rig else None
    return replay_run(Path(args.run_dir), rig, speed=args.speed, channel=args.channel,
                      interface=args.interface)


def _cmd_report(args: argparse.Namespace) -> int:
    from rig.report import write_report

    for path in write_report(Path(args.run_dir)):
        print(path)
    return EXIT_OK


def _cmd_monitor(args: argparse.Namespace) -> int:
    from rig.config import load_rig
    from rig.monitor import monitor

    return monitor(load_rig(args.rig), duration_s=args.duration, once=args.once)


def _cmd_compare(args: argparse.Namespace) -> int:
    from rig.compare import main as compare_main

    return compare_main(out_dir=Path(args.out), quick=args.quick, jobs=args.jobs)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rig", description="Hydraulic servo-actuator bench driver over CAN.")
    parser.add_argument("--version", action="version", version=f"rig {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser(
        "run", help="run an experiment (default: the paper's sine, ABSMC, simulated rig)"
    )
    run.add_argument("experiment", nargs="?", help="experiment TOML (default: the paper's sine)")
    run.add_argument("--rig", help="rig profile TOML (default: the embedded simulated rig)")
    run.add_argument("--controller", choices=("absmc", "smc", "pid"))
    run.add_argument("--duration", type=_positive, help="seconds (overrides the experiment)")
    run.add_argument("--lockstep", action="store_true",
                     help="advance the emulated plant one period per cycle, as fast as possible")
    run.add_argument("--no-dashboard", action="store_true", help="no live terminal view")
    run.add_argument("--no-record", action="store_true", help="no recorder process")
    run.add_argument("--clear-fault", action="store_true",
                     help="clear a latched conditioner fault during pre-roll")
    run.add_argument("--out", help="run folder (default: runs/<time>-<experiment>-<controller>)")
    run.add_argument("--quiet", action="store_true", help="print nothing but errors")
    run.set_defaults(func=_cmd_run)

    # Listed for the help only: main() hands `rig emulate ...` to rig.emulator.main as it is.
    sub.add_parser("emulate", help="run the conditioner + plant emulator as a CAN node",
                   add_help=False)

    replay = sub.add_parser("replay", help="play a run's raw CAN log back onto a bus")
    replay.add_argument("run_dir")
    replay.add_argument("--rig", help="rig profile naming the bus (default: the recorded one)")
    replay.add_argument("--interface")
    replay.add_argument("--channel")
    replay.add_argument("--speed", type=_positive, default=1.0)
    replay.set_defaults(func=_cmd_replay)

    report = sub.add_parser("report", help="plots and a markdown summary of a run folder")
    report.add_argument("run_dir")
    report.set_defaults(func=_cmd_report)

    monitor = sub.add_parser("monitor", help="watch a bus without running a controller")
    monitor.add_argument("--rig", help="rig profile TOML")
    monitor.add_argument("--duration", type=_positive)
    monitor.add_argument("--once", action="store_true", help="print one snapshot and exit")
    monitor.set_defaults(func=_cmd_monitor)

    compare = sub.add_parser("compare", help="the paper's comparative study on the emulator")
    compare.add_argument("--out", default="compare")
    compare.add_argument("--quick", action="store_true", help="short runs (for tests)")
    compare.add_argument("--jobs", type=int, default=0, help="worker processes (0: all cores)")
    compare.set_defaults(func=_cmd_compare)

    from rig.bench import register as register_bench

    register_bench(sub)
    from rig.margins import register as register_margins
    from rig.tune import register as register_tune

    register_margins(sub)
    register_tune(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["emulate"]:
        # The emulator parses its own options (rig emulate --help); argparse's REMAINDER
        # would refuse a leading option such as --lockstep.
        from rig.emulator import main as emulate_main

        return emulate_main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except RigError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return EXIT_STOPPED


if __name__ == "__main__":
    raise SystemExit(main())
