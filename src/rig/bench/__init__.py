"""Operating the physical bench: rig check, goto, center, calibrate and config.

Each command works on any rig profile: the physical bench (hil/rigs/bench.toml), a vcan pair, or
the embedded simulated rig when no --rig is given. The work is done by plain functions that take
a RigProfile and return structured results (check.run_check, motion.goto, calibrate.measure,
configure.read_all / write_params); the handlers here only parse, print and choose the exit
status. Millimetres, bar and milliseconds exist only here, at the edge; everything below is SI.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rig.errors import RigError
from rig.schema import argument, number, positive, register, section

EXIT_OK, EXIT_FAIL = 0, 1


# The bench commands' numbers (millimetres, bar and milliseconds: the edge of the program).
CLI = register("cli.bench", section(
    positive("seconds", "s", 3600.0, "check / calibrate capture length"),
    number("position_mm", "mm", -1000.0, 1000.0, "goto target (the soft limits bound it)"),
    positive("speed", "mm/s", 1000.0, "goto / center speed limit"),
    positive("accel", "mm/s²", 1e5, "goto / center acceleration limit"),
    number("hold", "s", 0.0, 3600.0, "goto / center hold time"),
    number("at_mm", "mm", -1000.0, 1000.0, "calibrate: where the piston is"),
    positive("watchdog_ms", "ms", 10_000.0, "config: the conditioner's watchdog"),
    number("position_range", "mm", -1000.0, 1000.0, "config: plausibility range"),
    number("pressure_max_bar", "bar", 0.0, 1000.0, "config: plausibility limit"),
    number("supply_min_bar", "bar", 0.0, 1000.0, "config: SUPPLY_LOW below this"),
))


def _arg(key: str):
    return argument(CLI[key])


def _console():
    from rich.console import Console

    return Console()


# ---------------------------------------------------------------------- check
def _cmd_check(args: argparse.Namespace) -> int:
    from rich.table import Table

    from rig.bench.check import FAIL, PASS, run_check
    from rig.config import load_rig

    rig = load_rig(args.rig, args.calibration)
    report = run_check(rig, seconds=args.seconds)
    table = Table(title=f"rig check: {report.rig} on {report.bus}")
    for column in ("item", "measured", "limit", "result"):
        table.add_column(column)
    style = {PASS: "green", FAIL: "bold red"}
    for row in report.rows:
        table.add_row(row.item, row.value, row.limit,
                      f"[{style.get(row.status, 'dim')}]{row.status}[/]")
    console = _console()
    console.print(table)
    for row in report.rows:
        if row.status == FAIL:
            console.print(f"[red]{row.item}[/]: {row.hint}", highlight=False)
    return EXIT_OK if report.ok else EXIT_FAIL


# ---------------------------------------------------------------------- goto / center
def _cmd_goto(args: argparse.Namespace) -> int:
    from rig.bench.motion import center, goto
    from rig.config import load_rig

    rig = load_rig(args.rig, args.calibration)
    kwargs = dict(speed=args.speed * 1e-3, accel=args.accel * 1e-3, hold_s=args.hold,
                  release=args.release, controller=args.controller,
                  lockstep=True if args.lockstep else None,
                  out_dir=Path(args.out) if args.out else None, clear_fault=args.clear_fault)
    if args.command == "center":
        result = center(rig, **kwargs)
    else:
        result = goto(rig, args.position_mm * 1e-3, **kwargs)
    _print_move(result, f"rig {args.command}")
    return EXIT_OK if result.reached else EXIT_FAIL


def _mm(value: float | None, digits: int = 3) -> str:
    return "–" if value is None else f"{value * 1e3:.{digits}f}"


def _print_move(result, title: str) -> None:
    from rich.table import Table

    from rig.bench.motion import TOLERANCE

    table = Table(title=title, show_header=False)
    rows = [
        ("start → target", f"{_mm(result.start_m)} → {_mm(result.target_m)} mm"),
        ("final (error)", f"{_mm(result.final_m)} mm ({_mm(result.error_m)} mm, tolerance "
                          f"{TOLERANCE * 1e3:g} mm)"),
        ("overshoot", f"{_mm(result.overshoot_m)} mm"),
        ("peak speed (reference)", f"{_mm(result.peak_speed_m_s, 1)} mm/s "
                                   f"({_mm(result.peak_reference_speed_m_s, 1)} mm/s; limit "
                                   f"{_mm(result.speed_limit_m_s, 1)} mm/s)"),
        ("profile", f"{result.profile_s:.2f} s"),
        ("exit", result.exit),
        ("run folder", result.run_dir),
    ]
    if result.stop_reason:
        rows.insert(-1, ("stop reason", result.stop_reason))
    for key, value in rows:
        table.add_row(key, value)
    console = _console()
    console.print(table)
    if result.speed_excess:  # the operator's limit is a promise: say when it was not kept
        console.print(f"[yellow]the piston exceeded the speed limit by "
                      f"{100 * result.speed_excess:.0f} % ({_mm(result.peak_speed_m_s, 1)} "
                      f"against {_mm(result.speed_limit_m_s, 1)} mm/s)[/]", highlight=False)


# ---------------------------------------------------------------------- calibrate
def _cmd_calibrate(args: argparse.Namespace) -> int:
    from rich.table import Table

    from rig.bench.calibrate import measure, write
    from rig.config import load_rig

    rig = load_rig(args.rig, args.calibration)
    result = measure(rig, seconds=args.seconds, at_m=args.at_mm * 1e-3,
                     pressures=args.pressures)
    old, new = result.old, result.new
    table = Table(title=f"rig calibrate: {result.path} ({result.samples} samples)")
    for column in ("offset", "old", "new", "raw mean"):
        table.add_column(column)
    table.add_row("position (mm)", f"{old.position_offset_m * 1e3:.4f}",
                  f"{new.position_offset_m * 1e3:.4f}", f"{result.means[0] * 1e3:.4f}")
    for name, o, n, m in (("pressure A (bar)", old.pressure_a_offset_pa,
                           new.pressure_a_offset_pa, result.means[1]),
                          ("pressure B (bar)", old.pressure_b_offset_pa,
                           new.pressure_b_offset_pa, result.means[2])):
        kept = "" if result.pressures else " (kept)"
        table.add_row(name, f"{o * 1e-5:.4f}", f"{n * 1e-5:.4f}{kept}", f"{m * 1e-5:.4f}")
    console = _console()
    console.print(table)
    if not args.yes:
        if not sys.stdin.isatty():
            print("rig: calibration not written (confirm with --yes)", file=sys.stderr)
            return EXIT_FAIL
        if input(f"write {result.path}? [y/N] ").strip().lower() not in ("y", "yes"):
            print("rig: calibration not written", file=sys.stderr)
            return EXIT_FAIL
    backup = write(result)
    console.print(f"written {result.path}" + (f" (previous kept as {backup})" if backup else ""),
                  highlight=False)
    return EXIT_OK


# ---------------------------------------------------------------------- config
def _cmd_config(args: argparse.Namespace) -> int:
    from rich.table import Table

    from rig.bench.configure import DISPLAY, ConfigRequestError, read_all, write_params
    from rig.bench.session import BenchSession
    from rig.config import load_rig

    rig = load_rig(args.rig)
    values: dict[str, int] = {}
    if args.watchdog_ms is not None:
        values["WATCHDOG_TIMEOUT_US"] = round(args.watchdog_ms * 1e3)
    if args.position_range is not None:
        lo, hi = args.position_range
        if lo >= hi:
            raise RigError(f"--position-range: MIN_MM {lo:g} must be below MAX_MM {hi:g}")
        values["POSITION_MIN_UM"], values["POSITION_MAX_UM"] = round(lo * 1e3), round(hi * 1e3)
    if args.pressure_max_bar is not None:
        values["PRESSURE_MAX_PA"] = round(args.pressure_max_bar * 1e5)
    if args.supply_min_bar is not None:
        values["SUPPLY_MIN_PA"] = round(args.supply_min_bar * 1e5)
    _check_int32(values)
    console = _console()
    try:
        with BenchSession(rig) as session:
            if values:
                changes = write_params(session, values)
                table = Table(title=f"rig config: written on {rig.bus.describe()}")
                for column in ("parameter", "old", "new"):
                    table.add_column(column)
                for old, new in changes:
                    table.add_row(old.name, old.shown, new.shown)
            else:
                table = Table(title=f"rig config: conditioner on {rig.bus.describe()}")
                for column in ("parameter", "value", "in the frame"):
                    table.add_column(column)
                for param in read_all(session):
                    unit = DISPLAY.get(param.name, ("", "", 1.0))[0]
                    table.add_row(param.name, param.shown, f"{param.value} {unit}")
    except ConfigRequestError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return EXIT_FAIL
    console.print(table)
    if values and rig.emulated:
        console.print("note: the embedded simulated rig lives only for this command; its "
                      "parameters are back to defaults in the next one", highlight=False)
    return EXIT_OK


_CONFIG_FLAGS = {"WATCHDOG_TIMEOUT_US": "--watchdog-ms", "POSITION_MIN_UM": "--position-range",
                 "POSITION_MAX_UM": "--position-range", "PRESSURE_MAX_PA": "--pressure-max-bar",
                 "SUPPLY_MIN_PA": "--supply-min-bar"}


def _check_int32(values: dict[str, int]) -> None:
    """CONFIG_REQ carries a signed 32-bit value: refuse what does not fit before the bus opens."""
    for name, value in values.items():
        if not -(2**31) <= value < 2**31:
            raise RigError(f"{_CONFIG_FLAGS.get(name, name)}: {float(value):.6g} in the frame "
                           f"({name}) does not fit the conditioner's 32-bit parameter")


# ---------------------------------------------------------------------- registration
CALIBRATION_HELP = ("calibration file instead of the profile's [calibration] file (e.g. one "
                    "rig calibrate --calibration wrote)")


RIG_HELP = "rig profile TOML (default: the embedded simulated rig)"


def add_subparser(subparsers) -> None:
    """Add check, goto, center, calibrate and config to the `rig` command's subparsers."""
    _add_check(subparsers)
    for name, text in (("goto", "move the piston to a position, smoothly, interlocks on"),
                       ("center", "move the piston to the middle of the soft limits")):
        _add_move(subparsers, name, text)
    _add_calibrate(subparsers)
    _add_config(subparsers)


def _add_check(subparsers) -> None:
    check = subparsers.add_parser("check", help="bring-up checklist of the conditioner and bus")
    check.add_argument("--rig", help=RIG_HELP)
    check.add_argument("--calibration", metavar="FILE", help=CALIBRATION_HELP)
    check.add_argument("--seconds", type=_arg("seconds"), default=1.0,
                       help="length of the disabled measurement window (default 1 s)")
    check.set_defaults(func=_cmd_check)


def _add_move(subparsers, name: str, text: str) -> None:
    move = subparsers.add_parser(name, help=text)
    if name == "goto":
        move.add_argument("position_mm", type=_arg("position_mm"), help="target position [mm]")
    move.add_argument("--rig", help=RIG_HELP)
    move.add_argument("--calibration", metavar="FILE", help=CALIBRATION_HELP)
    move.add_argument("--speed", type=_arg("speed"), default=20.0, metavar="MM_S",
                      help="speed limit [mm/s] (default 20)")
    move.add_argument("--accel", type=_arg("accel"), default=200.0, metavar="MM_S2",
                      help="acceleration limit [mm/s²] (default 200)")
    move.add_argument("--hold", type=_arg("hold"), default=1.0, metavar="S",
                      help="hold the target under control this long, then stop (default 1)")
    move.add_argument("--release", action="store_true",
                      help="safe stop as soon as the profile has ended")
    move.add_argument("--controller", choices=("absmc", "pid"), default="absmc")
    move.add_argument("--lockstep", action="store_true",
                      help="simulated rig only: as fast as possible")
    move.add_argument("--clear-fault", action="store_true",
                      help="clear a latched conditioner fault during pre-roll")
    move.add_argument("--out", help="run folder (default: runs/<time>-goto-<mm>)")
    move.set_defaults(func=_cmd_goto)


def _add_calibrate(subparsers) -> None:
    cal = subparsers.add_parser("calibrate", help="measure sensor zero offsets at rest")
    cal.add_argument("--rig", help=RIG_HELP)
    cal.add_argument("--calibration", metavar="FILE",
                     help="file to write instead of the profile's [calibration] file (on the "
                          "simulated rig: one in your own folder, then --calibration FILE on "
                          "run, goto, center and check)")
    cal.add_argument("--seconds", type=_arg("seconds"), default=2.0,
                     help="capture length (default 2)")
    cal.add_argument("--at-mm", type=_arg("at_mm"), default=0.0,
                     help="where the piston is now [mm] (default 0: mid-stroke)")
    cal.add_argument("--pressures", action="store_true",
                     help="the system is depressurised: zero both chamber pressures too")
    cal.add_argument("--yes", action="store_true", help="write without asking")
    cal.set_defaults(func=_cmd_calibrate)


def _add_config(subparsers) -> None:
    cfg = subparsers.add_parser("config", help="read or set the conditioner's parameters")
    cfg.add_argument("--rig", help=RIG_HELP)
    cfg.add_argument("--watchdog-ms", type=_arg("watchdog_ms"), metavar="N")
    cfg.add_argument("--position-range", type=_arg("position_range"), nargs=2,
                     metavar=("MIN_MM", "MAX_MM"))
    cfg.add_argument("--pressure-max-bar", type=_arg("pressure_max_bar"), metavar="X")
    cfg.add_argument("--supply-min-bar", type=_arg("supply_min_bar"), metavar="X")
    cfg.set_defaults(func=_cmd_config)
