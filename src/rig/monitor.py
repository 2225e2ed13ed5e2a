"""`rig monitor`: watch a bus without running a controller.

A passive node: it only listens, so it can sit beside a run started elsewhere (another process,
another PC, the bench's own controller) and show the conditioner's view — positions, pressures,
the commands on the wire, states, faults and error counts — in the same dashboard as `rig run`.
It decodes with the same compiled codecs as the host; a frame it cannot decode is counted by
kind, never a crash.
"""

from __future__ import annotations

import time
from collections import Counter
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import can
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table

from rig.bus import Link, open_bus
from rig.config import RigProfile
from rig.dashboard import DashboardState, render
from rig.protocol import DecodeError, UnknownIdError, load_protocol
from rig.record.layout import make_cycle_records
from rig.sim import EmbeddedRig

BATCH = 200


class BusView:
    """What a listener has learnt from the frames it saw."""

    def __init__(self, dbc: Path | None = None) -> None:
        self.protocol = load_protocol(dbc)
        self.counts: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self.command = (0.0, 0)
        self.status: dict[str, Any] = {}
        self.aux: dict[str, Any] = {}
        self.t0: float | None = None
        self.rows: list[dict[str, float]] = []
        self.feedbacks = 0

    def take(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.errors["error frames"] += 1
            return
        try:
            name, values = self.protocol.decode_any(msg.arbitration_id, msg.data)
        except UnknownIdError:
            self.errors["unknown id"] += 1
            return
        except DecodeError as exc:
            self.errors[type(exc).__name__] += 1
            return
        self.counts[name] += 1
        if self.t0 is None:
            self.t0 = msg.timestamp
        if name == "COMMAND":
            self.command = (values["ValveVoltage"], values["Enable"])
        elif name == "STATUS":
            self.status = values
        elif name == "AUX":
            self.aux = values
        elif name == "FEEDBACK":
            self.feedbacks += 1
            pa, pb = values["PressureA"], values["PressureB"]
            u = self.command[0]
            state = self.status.get("State", 3 if values["Fault"] else (
                2 if values["Enabled"] else 1))
            self.rows.append({
                "seq": self.feedbacks, "t": msg.timestamp - self.t0, "y": values["Position"],
                "x1": values["Position"], "pA": pa, "pB": pb, "PL": pa - pb, "u": u,
                "sat": 1 if abs(u) >= 24.0 else 0,
                "f_load": self.aux.get("LoadForce", float("nan")),
                "cond_state": state, "cond_fault": self.status.get("FaultCode", 0),
                "rx_frames": sum(self.counts.values()),
                "crc_errors": self.errors["CrcError"],
            })

    def drain_rows(self, state: DashboardState) -> None:
        if self.rows:
            state.update(make_cycle_records(self.rows))
            self.rows.clear()

    def table(self) -> Table:
        table = Table(title="frames seen")
        table.add_column("message")
        table.add_column("count", justify="right")
        for name in self.protocol.codecs:
            table.add_row(name, str(self.counts.get(name, 0)))
        for name, n in sorted(self.errors.items()):
            table.add_row(f"[red]{name}[/red]", str(n))
        return table


def monitor(rig: RigProfile, duration_s: float | None = None, once: bool = False,
            console: Console | None = None) -> int:
    """Listen on the rig's bus and show what passes; returns 0, or 1 if nothing was seen."""
    console = console or Console()
    view = BusView(rig.dbc_file)
    # The embedded rig has no other node: watch its idle conditioner (built, and its DBC
    # checked, before any bus is opened).
    embedded = (EmbeddedRig.from_profile(rig, _idle_experiment(), lockstep=False)
                if rig.emulated else None)
    state = DashboardState()
    state.set_control(run_state="MONITOR", meta={"bus": rig.bus.describe(), "policy": "-",
                                                 "experiment": "monitor", "controller": "none"})
    end = None if duration_s is None else time.monotonic() + duration_s
    if once and end is None:
        end = time.monotonic() + 2.0
    with ExitStack() as stack:
        link = Link(open_bus(rig.bus, source=rig.source))
        stack.callback(link.close)
        if embedded is not None:
            embedded.start(stack, threaded=True)
        live = None if once else stack.enter_context(
            Live(render(state), console=console, auto_refresh=False))
        next_draw = 0.0
        try:
            while end is None or time.monotonic() < end:
                for _ in range(BATCH):
                    msg = link.recv(0.05)
                    if msg is None:
                        break
                    view.take(msg)
                view.drain_rows(state)
                if live is not None and time.monotonic() >= next_draw:
                    live.update(Group(render(state), view.table()), refresh=True)
                    next_draw = time.monotonic() + 0.25
        except KeyboardInterrupt:
            pass
    view.drain_rows(state)
    if once:
        console.print(render(state))
    console.print(view.table())
    return 0 if sum(view.counts.values()) else 1


def _idle_experiment():
    from rig.config import load_experiment

    return load_experiment(None)
