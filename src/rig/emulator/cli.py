"""`rig emulate`: the emulator as its own process on a CAN bus (vcan0 by default).

The emulator thread blocks in bus.recv; the main thread only sleeps (waking every 0.1 s) to
print a line per second or on a change of state, and turns Ctrl-C / SIGTERM into a clean stop
with a final tally. The signal handler only sets a plain attribute: it runs in the main thread
between two bytecodes, and one that took a lock (threading.Event.set does) deadlocks whenever
the signal lands while the main thread holds that lock, e.g. inside Event.wait; the process
then hangs without its tally until it is killed. Every error it can foresee (arguments, the
rig profile, the plant, a bus that cannot be opened) is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can

from rig.emulator.conditioner import Emulator
from rig.emulator.config import (
    FIELDS,
    EmulatorConfig,
    check_against_plant,
    emulator_config_from_table,
    emulator_paths,
)
from rig.emulator.faults import EmulatorConfigError
from rig.errors import ConfigError
from rig.plant import PlantConfigError, PlantParams, load_plant
from rig.protocol import DbcError, load_protocol
from rig.protocol.fingerprint import describe
from rig.schema import argument, integer, positive, section, text
from rig.tomlschema import read_toml

PROG = "rig emulate"


_DURATION = positive("duration", "s", 1e7, "rig emulate --duration")
# The [bus] keys this node reads (the host's rig.config declares the same three).
BUS_FIELDS = section(
    text("interface", "python-can interface"),
    text("channel", "python-can channel"),
    integer("bitrate", 10_000, 1_000_000, "bit/s"),
)

# The [bus] key only the host reads (python-can options of its own interface).
HOST_BUS_KEYS = {"options"}


class UsageError(Exception):
    """A bad command line or rig profile; the message is the one line to print."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Emulate the signal conditioner and the hydraulic "
                     "actuator as a CAN node (frames of dbc/conditioner.dbc).")
    parser.add_argument("--interface", help="python-can interface (default socketcan)")
    parser.add_argument("--channel", help="bus channel (default vcan0)")
    parser.add_argument("--bitrate", type=argument(BUS_FIELDS["bitrate"]),
                        help="bit/s (default: the bus's own)")
    parser.add_argument("--rig", type=Path, help="rig profile TOML ([bus] and [emulator])")
    parser.add_argument("--lockstep", action="store_true",
                        help="plant time advanced by the frames (deterministic), not real time")
    parser.add_argument("--seed", type=argument(FIELDS["seed"]), help="sensor-noise seed")
    parser.add_argument("--plant", help="plant: 'paper', 'bench' or a TOML path")
    parser.add_argument("--duration", type=argument(_DURATION),
                        help="stop after this many seconds")
    return parser


def add_subparser(subparsers) -> None:
    """Add `rig emulate` to the `rig` command's subparsers (argparse alone: the emulator knows
    nothing of the host's CLI).

    The emulator parses its own options, so `rig emulate --help` and its errors read as they do
    from main(). The subparser takes every word after `emulate` as it is: with no option prefix
    of its own ("\0" never starts an argument) a leading --lockstep is a word, which a REMAINDER
    beside the usual "-" prefix would refuse as an unknown option.
    """
    parser = subparsers.add_parser("emulate", help="run the conditioner + plant emulator as a "
                                   "CAN node", add_help=False, prefix_chars="\0")
    parser.add_argument("argv", nargs=argparse.REMAINDER)
    parser.set_defaults(func=_cmd_emulate)


def _cmd_emulate(args: argparse.Namespace) -> int:
    return main(args.argv)


def read_rig(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """The [bus] (interface, channel, bitrate) and [emulator] tables of a rig profile.

    Other tables and other [bus] keys belong to the host's configuration (`rig run` checks
    them); these are checked here by the same schema fields.
    """
    try:
        doc = read_toml(path)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    bus = doc.get("bus", {})
    emulator = doc.get("emulator", {})
    if not isinstance(bus, dict) or not isinstance(emulator, dict):
        raise UsageError(f"{path}: [bus] and [emulator] must be tables")
    kept: dict[str, Any] = {}
    for key, f in BUS_FIELDS.items():
        if key in bus:
            try:
                kept[key] = f.check(bus[key], f"{path}: bus.{key}")
            except ConfigError as exc:
                raise UsageError(str(exc)) from None
    unknown = sorted(set(bus) - set(BUS_FIELDS) - HOST_BUS_KEYS)
    if unknown:  # a misspelt channel would put this node on another bus than the host's
        raise UsageError(f"{path}: bus.{unknown[0]}: unknown key")
    return kept, emulator


def _settings(args: argparse.Namespace) -> tuple[dict[str, Any], EmulatorConfig]:
    bus: dict[str, Any] = {"interface": "socketcan", "channel": "vcan0"}
    config = EmulatorConfig()
    if args.rig is not None:
        rig_bus, table = read_rig(args.rig)
        bus.update(rig_bus)
        # paths in the profile are from its folder, as `rig run` reads them
        config = emulator_config_from_table(emulator_paths(table, args.rig, str(args.rig)),
                                            str(args.rig))
    for key in ("interface", "channel", "bitrate"):
        if getattr(args, key) is not None:
            bus[key] = getattr(args, key)
    changes: dict[str, Any] = {}
    if args.lockstep:
        changes["mode"] = "lockstep"
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.plant is not None:
        changes["plant"] = args.plant
    if args.duration is not None and not args.duration > 0:
        raise UsageError("--duration: must be > 0 seconds")
    return bus, dataclasses.replace(config, **changes)


def _plant(args: argparse.Namespace, config: EmulatorConfig) -> PlantParams:
    """The plant the emulator runs, checked against its settings (step, start) before any bus
    is opened; an error names where the plant was given (--plant, or the profile's key)."""
    profile = "emulator" if args.rig is None else f"{args.rig}: emulator"
    try:
        params = load_plant(config.plant)
    except PlantConfigError as exc:
        raise UsageError(f"{'--plant' if args.plant else profile + '.plant'}: {exc}") from None
    check_against_plant(config, params, profile)
    return params


def _line(emu: Emulator) -> str:
    y_mm = emu.plant.y * 1e3
    return (f"t {emu.time:8.1f} s  {emu.state_name:<8} fault {emu.fault_name:<14} "
            f"y {y_mm:+8.3f} mm  u {emu.valve_voltage:+7.3f} V  rx {emu.rx_frames} "
            f"tx {emu.tx_frames}  wd {emu.watchdog_trips} crc {emu.crc_errors} "
            f"cnt {emu.counter_errors} late {emu.late_commands}")


def _tally(emu: Emulator, elapsed: float) -> str:
    faults = ", ".join(f"{name}@{t:.3f}s" for t, name in emu.fault_history) or "none"
    return (f"{PROG}: stopped after {elapsed:.1f} s: rx {emu.rx_frames} tx {emu.tx_frames} "
            f"syncs {emu.syncs} commands {emu.commands} watchdog trips {emu.watchdog_trips} "
            f"crc errors {emu.crc_errors} counter errors {emu.counter_errors} "
            f"late commands {emu.late_commands} dlc errors {emu.dlc_errors} "
            f"unknown ids {emu.unknown_ids} tx errors {emu.tx_errors}; faults: {faults}")


def main(argv: Sequence[str] | None = None) -> int:
    """Body of `rig emulate`; returns the exit status (0 on Ctrl-C/SIGTERM/--duration)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--"]:  # `rig emulate -- --lockstep ...`: argparse's REMAINDER keeps the "--"
        argv = argv[1:]
    try:
        args = _parser().parse_args(argv)
        empty = [key for key, value in vars(args).items() if value == ""]
        if empty:  # as `rig`'s own commands: taken as absent, '' gave the default silently
            raise UsageError(f"argument --{empty[0]}: an empty value (leave the argument out "
                             "for its default)")
        bus_args, config = _settings(args)
        params = _plant(args, config)
        protocol = load_protocol(config.dbc)
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except (UsageError, EmulatorConfigError, PlantConfigError, DbcError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    where = f"{bus_args['interface']}:{bus_args['channel']}"
    rate = f" @ {bus_args['bitrate']} bit/s" if "bitrate" in bus_args else ""
    try:
        bus = can.Bus(**bus_args)
    except Exception as exc:  # python-can raises many types for a missing interface or device
        reason = " ".join(str(exc).split()) or type(exc).__name__
        print(f"{PROG}: error: cannot open bus {where}: {reason}", file=sys.stderr)
        return 2
    try:  # whatever ends the node, a signal while the emulator is being built included
        return _serve(bus, config, protocol, params, args, where + rate)
    finally:
        bus.shutdown()


def _serve(bus: can.BusABC, config: EmulatorConfig, protocol, params: PlantParams,
           args: argparse.Namespace, where: str) -> int:
    """Run the emulator on the open bus (`where`: its name for the operator) until a signal or
    --duration, then print its tally; the caller shuts the bus down."""
    try:
        emu = Emulator(bus, config, protocol=protocol, plant_params=params)
    except ValueError as exc:  # e.g. y0 outside the plant's stroke
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    stop = _StopRequest()
    previous = stop.install()
    print(f"{PROG}: bus {where}, plant {params.name}, mode {config.mode}, "
          f"seed {config.seed}, watchdog {config.watchdog_s * 1e3:g} ms, "
          f"{len(config.faults)} scheduled faults, contract {describe(protocol.fingerprint)} "
          f"({protocol.path}, protocol {protocol.version})", flush=True)
    start = time.monotonic()
    emu.start_thread()
    try:
        last_print, last_state = start, None
        while not stop.requested:
            now = time.monotonic()
            state = (emu.state, emu.fault_code)
            if state != last_state or now - last_print >= 1.0:
                print(_line(emu), flush=True)
                last_print, last_state = now, state
            if args.duration is not None and now - start >= args.duration:
                break
            time.sleep(_CONSOLE_POLL_S)
    except KeyboardInterrupt:  # SIGINT before the handler, or where it could not be installed
        pass
    finally:
        emu.stop()
    print(_tally(emu, time.monotonic() - start), flush=True)
    stop.restore(previous)
    return 0


_CONSOLE_POLL_S = 0.1  # how often the console looks at the emulator's state (and at a stop)
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _StopRequest:
    """SIGINT/SIGTERM -> `requested`, set by a handler that takes no lock (see the module doc).

    The handlers stay until the tally is printed, so a second signal cannot cut it off.
    """

    def __init__(self) -> None:
        self.requested = False

    def _handle(self, signum: int, frame: object) -> None:
        self.requested = True

    def install(self) -> dict[int, Any]:
        """Install the handlers (main thread only; elsewhere the caller handles signals)."""
        previous: dict[int, Any] = {}
        for signum in _STOP_SIGNALS:
            try:
                previous[signum] = signal.signal(signum, self._handle)
            except ValueError:  # not the main thread
                break
        return previous

    @staticmethod
    def restore(previous: dict[int, Any]) -> None:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
