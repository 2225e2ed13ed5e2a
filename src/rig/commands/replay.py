"""`rig replay RUN_DIR`: put a recorded run's raw CAN traffic back on a bus.

The bus is the one recorded in the run's config.json unless a rig profile or --interface /
--channel name another; replaying onto the embedded virtual bus would reach nobody, so that is
refused with the way out.
"""

from __future__ import annotations

from pathlib import Path

from rig.commands import CLI
from rig.config import BusSettings, RigProfile, load_rig
from rig.errors import ConfigError, RigError
from rig.host.bus import open_bus
from rig.host.rundir import RunFolder
from rig.record.replay import ReplayError, replay
from rig.schema import argument


def _recorded_bus(run_dir: Path) -> BusSettings | None:
    try:
        doc = RunFolder(run_dir).read_json(RunFolder.CONFIG)
        bus = doc["rig"]["bus"]
        return BusSettings(interface=bus["interface"], channel=str(bus["channel"]),
                           bitrate=int(bus.get("bitrate", 1_000_000)))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def replay_run(run_dir: Path, rig: RigProfile | None, speed: float = 1.0,
               channel: str | None = None, interface: str | None = None) -> int:
    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir}: no such run folder")
    settings = rig.bus if rig is not None and rig.source is not None else _recorded_bus(run_dir)
    if settings is None:
        settings = BusSettings()
    if interface or channel:
        settings = BusSettings(interface=interface or settings.interface,
                               channel=channel or settings.channel, bitrate=settings.bitrate)
    if settings.interface == "virtual":
        raise ConfigError(f"{run_dir}: recorded on an in-process virtual bus; replay onto a "
                          "real one with --rig RIG.toml or --interface/--channel")
    bus = open_bus(settings)
    try:
        sent = replay(run_dir, bus, speed=speed)
    except ReplayError as exc:
        raise RigError(str(exc)) from None
    finally:
        bus.shutdown()
    print(f"rig replay: {sent} frames from {run_dir} onto {settings.describe()}")
    return 0


def add_subparser(subparsers) -> None:
    """Add `rig replay` to the `rig` command's subparsers."""
    replay_ = subparsers.add_parser("replay", help="play a run's raw CAN log back onto a bus")
    replay_.add_argument("run_dir")
    replay_.add_argument("--rig", help="rig profile naming the bus (default: the recorded one)")
    replay_.add_argument("--interface")
    replay_.add_argument("--channel")
    replay_.add_argument("--speed", type=argument(CLI["speed"]), default=1.0)
    replay_.set_defaults(func=_cmd_replay)


def _cmd_replay(args) -> int:
    rig = load_rig(args.rig) if args.rig else None
    return replay_run(Path(args.run_dir), rig, speed=args.speed, channel=args.channel,
                      interface=args.interface)
