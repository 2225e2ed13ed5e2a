"""Helpers for the bench command tests: a simulated rig on a test's own channel, the CLI, a tap.

The tap is a third node on the virtual channel: it sees every frame host and emulator exchange,
exactly as `candump` would on the bench, so a test can say what was (or was not) sent.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import can

from rig.cli import build_parser
from rig.config import RigProfile, parse_rig
from rig.errors import RigError
from rig.protocol import load_protocol

PROTOCOL = load_protocol()


def sim_rig(channel: str, *, emulator: dict[str, Any] | None = None,
            source: Path | None = None, **tables: Any) -> RigProfile:
    """The embedded simulated rig (bench plant, seeded) on `channel`, with extra tables."""
    doc: dict[str, Any] = {"name": "test-sim", "bus": {"interface": "virtual", "channel": channel},
                           "emulator": {"plant": "bench", "seed": 5, **(emulator or {})}, **tables}
    return parse_rig(doc, str(source or "<test rig>"), source)


def rig_toml(path: Path, channel: str, extra: str = "") -> Path:
    """A rig profile file for the CLI tests (same rig as sim_rig)."""
    path.write_text(
        f'name = "test-sim"\n[bus]\ninterface = "virtual"\nchannel = "{channel}"\n'
        f'[emulator]\nplant = "bench"\nseed = 5\n{extra}')
    return path


def run_cli(argv: list[str]) -> int:
    """`rig ARGV` as rig.cli.main parses and dispatches it (signals and the last resort aside)."""
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except RigError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return 2


class Tap:
    """Every frame on a virtual channel, decoded on demand."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[can.Message] = []

    def __enter__(self) -> Tap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.bus.shutdown()

    def collect(self) -> list[can.Message]:
        message = self.bus.recv(0.0)
        while message is not None:
            self.frames.append(message)
            message = self.bus.recv(0.0)
        return self.frames

    def decoded(self, name: str) -> list[dict[str, float]]:
        codec = PROTOCOL[name]
        return [codec.decode_dict(m.data) for m in self.collect()
                if m.arbitration_id == codec.frame_id]
