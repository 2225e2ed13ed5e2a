"""The `rig` command: one entry point, one line per error, never a traceback.

Exit statuses (README, "Exit status"): 0 completed; 1 stopped (the run ended early and said
why, a check failed, a move missed its target); 2 bad input or cannot start (configuration,
arguments, files, bus, run folder, shared memory), with nothing sent; 70 internal error, the
traceback saved to a file the one line names; 128 + the signal's number (130 SIGINT, 143
SIGTERM) when a signal ends a command outside a run (a run stops safely on it and exits 1).
"""

from __future__ import annotations

import _signal  # the C module: `import signal` builds its enums first, ~40 ms on a slow host
import os
import sys

SIGNALS = (_signal.SIGINT, _signal.SIGTERM)
_NAMES = {_signal.SIGINT: "SIGINT", _signal.SIGTERM: "SIGTERM"}


def _early_interrupt(signum: int, _frame: object) -> None:
    """Before main() runs nothing needs cleaning up: say so on one line and exit."""
    os.write(2, f"rig: interrupted ({_NAMES[signum]})\n".encode())
    os._exit(128 + signum)


def install_signal_handlers(handler=None) -> dict[int, object]:
    """Route SIGINT and SIGTERM to `handler` (default: raise Interrupted); returns the
    handlers they had.

    A signal its starter ignores (nohup, a shell's background job) stays ignored.
    """
    previous = {}
    for s in SIGNALS:
        if _signal.getsignal(s) is not _signal.SIG_IGN:
            previous[s] = _signal.signal(s, handler or _interrupt)
    return previous


# When this module is the `rig` command (the console script or `python -m rig.cli`), as soon
# as it is imported, before anything heavier: a signal while the rest of it imports must not
# kill the process silently or with a traceback. (Only the interpreter's own start-up, before
# this line, is left to the default handlers.) Not when a program or a test imports it, nor in
# the helper processes multiprocessing spawns (they import it with the command's script, under
# the command's argv, and handle signals their own way).
if ((__name__ == "__main__" or os.path.basename(sys.argv[0]) == "rig")
        and "multiprocessing.spawn" not in sys.modules):
    install_signal_handlers(_early_interrupt)

import argparse  # noqa: E402 - after the handlers, on purpose
import signal  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import TYPE_CHECKING  # noqa: E402

from rig import __version__  # noqa: E402
from rig.errors import Interrupted, RigError  # noqa: E402
from rig.schema import argument, integer, positive, register, section  # noqa: E402

if TYPE_CHECKING:
    from rig.host.summary import RunSummary

EXIT_OK = 0
EXIT_STOPPED = 1
EXIT_USAGE = 2
EXIT_INTERNAL = 70  # EX_SOFTWARE (sysexits.h)


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line: `rig: error: <reason>`."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


CLI = register("cli", section(
    positive("duration", "s", 86400.0, "rig run / rig monitor --duration"),
    positive("speed", "×", 1000.0, "rig replay --speed"),
    integer("jobs", 0, 256, "rig compare --jobs (0: all cores)"),
))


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
        ("lateness p50/p99/max", "{} / {} / {} µs".format(*(
            _fmt(v) for v in (lat.p50, lat.p99, lat.max)))),
        ("compute p50/p99/max", "{} / {} / {} µs".format(*(
            _fmt(v) for v in (comp.p50, comp.p99, comp.max)))),
        ("deadline misses", f"{timing.deadline_misses} (longest streak "
                            f"{timing.longest_miss_streak})"),
        ("feedback missing", str(timing.feedback_missing)),
        ("recorded cycles", str(recording.cycles_recorded)),
        ("run folder", summary.run_dir or ""),
    ]
    for key, value in rows:
        table.add_row(key, value)
    Console(stderr=True).print(table)


def _fmt(value: object) -> str:
    return f"{value:.3f}" if isinstance(value, (int, float)) else "–"


def _cmd_replay(args: argparse.Namespace) -> int:
    from rig.commands.replay import replay_run
    from rig.config import load_rig

    rig = load_rig(args.rig) if args.rig else None
    return replay_run(Path(args.run_dir), rig, speed=args.speed, channel=args.channel,
                      interface=args.interface)


def _cmd_report(args: argparse.Namespace) -> int:
    from rig.commands.report import ReportDependencyError, ReportError, write_report

    try:
        written = write_report(Path(args.run_dir))
    except (ReportError, ReportDependencyError) as exc:
        raise RigError(str(exc)) from None
    for path in written:
        print(path)
    return EXIT_OK


def _cmd_monitor(args: argparse.Namespace) -> int:
    from rig.commands.monitor import monitor
    from rig.config import load_rig

    return monitor(load_rig(args.rig), duration_s=args.duration, once=args.once)


def _cmd_compare(args: argparse.Namespace) -> int:
    from rig.compare import main as compare_main

    return compare_main(out_dir=Path(args.out), quick=args.quick, jobs=args.jobs,
                        overwrite=args.overwrite)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rig", description="Hydraulic servo-actuator bench driver over CAN.")
    parser.add_argument("--version", action="version", version=f"rig {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser(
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

    # Listed for the help only: main() hands `rig emulate ...` to rig.emulator.main as it is.
    sub.add_parser("emulate", help="run the conditioner + plant emulator as a CAN node",
                   add_help=False)

    replay = sub.add_parser("replay", help="play a run's raw CAN log back onto a bus")
    replay.add_argument("run_dir")
    replay.add_argument("--rig", help="rig profile naming the bus (default: the recorded one)")
    replay.add_argument("--interface")
    replay.add_argument("--channel")
    replay.add_argument("--speed", type=argument(CLI["speed"]), default=1.0)
    replay.set_defaults(func=_cmd_replay)

    report = sub.add_parser("report", help="plots and a markdown summary of a run folder")
    report.add_argument("run_dir")
    report.set_defaults(func=_cmd_report)

    monitor = sub.add_parser("monitor", help="watch a bus without running a controller")
    monitor.add_argument("--rig", help="rig profile TOML")
    monitor.add_argument("--duration", type=argument(CLI["duration"]))
    monitor.add_argument("--once", action="store_true", help="print one snapshot and exit")
    monitor.set_defaults(func=_cmd_monitor)

    compare = sub.add_parser("compare", help="the paper's comparative study on the emulator")
    compare.add_argument("--out", default="compare")
    compare.add_argument("--overwrite", action="store_true",
                         help="reuse a non-empty --out: its study and run files are removed")
    compare.add_argument("--quick", action="store_true", help="short runs (for tests)")
    compare.add_argument("--jobs", type=argument(CLI["jobs"]), default=0,
                         help="worker processes (0: all cores)")
    compare.set_defaults(func=_cmd_compare)

    from rig.bench import register as register_bench
    from rig.commands.export import register as register_export
    from rig.commands.runs import register as register_runs
    from rig.identify import register as register_identify
    from rig.margins import register as register_margins
    from rig.tune import register as register_tune

    for add_command in (register_bench, register_export, register_identify, register_margins,
                        register_tune, register_runs):
        add_command(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; every way it can end is one line at most and an exit status."""
    signals = SIGNALS
    previous = install_signal_handlers()
    try:
        return _dispatch(sys.argv[1:] if argv is None else list(argv))
    except KeyboardInterrupt as exc:  # Interrupted (SIGTERM or SIGINT) or Python's own SIGINT
        _ignore(signals)
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"rig: interrupted ({signal.Signals(signum).name})", file=sys.stderr)
        return 128 + signum
    except RigError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # the machine refused (disk full, permissions): not rig's bug
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"rig: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # the last resort: one line, the traceback kept in a file
        _ignore(signals)
        print(f"rig: internal error: {_one_line(exc)} ({_saved(exc)})", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _dispatch(argv: list[str]) -> int:
    if argv[:1] == ["emulate"]:
        # The emulator parses its own options (rig emulate --help); argparse's REMAINDER
        # would refuse a leading option such as --lockstep.
        from rig.emulator import main as emulate_main

        return emulate_main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    return func(args)


def _interrupt(signum: int, _frame: object) -> None:
    """SIGINT and SIGTERM outside a run (which installs its own, safe-stopping handler)."""
    raise Interrupted(signum)


def _ignore(signals: tuple[signal.Signals, ...]) -> None:
    """A second signal while the last line is printed must not become a traceback."""
    for s in signals:
        signal.signal(s, signal.SIG_IGN)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:300]}" if text else type(exc).__name__


def _saved(exc: BaseException) -> str:
    """Write exc's traceback to the run folder (when a run had one) or rig's state folder
    ($XDG_STATE_HOME/rig, ~/.local/state/rig, else the temporary folder); say where."""
    import tempfile
    import traceback
    from datetime import datetime

    from rig.host import rundir

    text = "".join(traceback.format_exception(exc))
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    name = f"traceback-{stamp}-{os.getpid()}.txt"
    state = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state") / "rig"
    candidates = [Path(tempfile.gettempdir()) / "rig" / name, state / name]
    if rundir.ACTIVE is not None:
        candidates.append(rundir.RunFolder(rundir.ACTIVE).traceback)
    for path in reversed(candidates):
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
        except OSError:
            continue
        return f"traceback saved in {path}"
    return "the traceback could not be saved anywhere"


if __name__ == "__main__":
    raise SystemExit(main())
