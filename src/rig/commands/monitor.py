"""`rig monitor`: watch a bus without running a controller.

A passive node: it only listens, so it can sit beside a run started elsewhere (another process,
another PC, the bench's own controller) and show the conditioner's view — positions, pressures,
the commands on the wire, states, faults and error counts — in the same dashboard as `rig run`.
It decodes with the same compiled codecs as the host; a frame it cannot decode is counted by
kind, never a crash.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections import Counter
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import can
from rich.console import Console
from rich.live import Live
from rich.table import Table

from rig.commands import CLI
from rig.config import RigProfile, load_rig
from rig.dashboard import DashboardState, render
from rig.host.bus import Link, open_bus
from rig.host.embedded import EmbeddedRig
from rig.protocol import DecodeError, UnknownIdError, load_protocol
from rig.record.layout import CondState, make_cycle_records
from rig.schema import argument

BATCH = 200


#: The host's identifiers: what a listener counts as "host tx".
HOST_FRAMES = frozenset(("SYNC", "COMMAND", "CONFIG_REQ"))
KEYS = "Ctrl-C: leave (the monitor only listens: it sends nothing and cannot stop a run)"


class BusView:
    """What a listener has learnt from the frames it saw."""

    def __init__(self, dbc: Path | None = None) -> None:
        self.protocol = load_protocol(dbc)
        self.counts: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self.command = 0.0
        self.status: dict[str, Any] = {}
        self.status_time: float | None = None
        self.diag: dict[str, Any] = {}
        self.aux: dict[str, Any] = {}
        self.t0: float | None = None
        self.rows: list[dict[str, float]] = []
        self.feedbacks = 0
        self._fed_since_status = False

    def take(self, msg: can.Message) -> None:
        """Count and decode one frame; FEEDBACK (and, on an idle bus, STATUS) makes a record."""
        if self.t0 is None:
            self.t0 = msg.timestamp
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
        if name == "COMMAND":
            self.command = values["ValveVoltage"] if values["Enable"] else 0.0
        elif name == "STATUS":
            self.status, self.status_time = values, msg.timestamp
            if not self._fed_since_status:  # an idle bus: the conditioner's word is all there is
                self.rows.append(self._row(msg.timestamp, {}))
            self._fed_since_status = False
        elif name == "DIAG":
            self.diag = values
        elif name == "AUX":
            self.aux = values
        elif name == "FEEDBACK":
            self.feedbacks += 1
            self._fed_since_status = True
            pa, pb, u = values["PressureA"], values["PressureB"], self.command
            self.rows.append(self._row(msg.timestamp, {
                "y": values["Position"], "x1": values["Position"], "pA": pa, "pB": pb,
                "PL": pa - pb, "u": u, "sat": 1 if abs(u) >= 24.0 else 0,
            }))

    def _row(self, timestamp: float, values: dict[str, float]) -> dict[str, float]:
        """A cycle record of what was seen up to ``timestamp``, with the bus counters."""
        host = sum(n for name, n in self.counts.items() if name in HOST_FRAMES)
        state = self.status.get("State", CondState.BOOT)
        return {
            "seq": len(self.rows), "t": timestamp - (self.t0 or timestamp),
            "f_load": self.aux.get("LoadForce", float("nan")),
            "cond_state": state, "cond_fault": self.status.get("FaultCode", 0),
            "tx_frames": host, "rx_frames": sum(self.counts.values()) - host,
            "crc_errors": self.errors["CrcError"], "counter_errors": 0,
            "error_frames": self.errors["error frames"], **values,
        }

    def publish(self, state: DashboardState, now: float) -> None:
        """Hand the new records and the conditioner's last STATUS / DIAG to the dashboard."""
        if self.rows:
            state.update(make_cycle_records(self.rows))
            self.rows.clear()
        if self.status_time is not None:
            status = self.protocol.status
            state.set_status(
                state=status.choice("State", self.status["State"]),
                fault=status.choice("FaultCode", self.status["FaultCode"]),
                age_s=max(0.0, now - self.status_time),
                watchdog_trips=self.status["WatchdogTrips"],
            )
        if self.diag:
            state.set_status(crc=self.diag["CrcErrors"], counter=self.diag["CounterErrors"],
                             late=self.diag["LateCommands"])
        state.set_status(frames={**self.counts, **self.errors})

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
    state = DashboardState(keys=KEYS)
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
        with _signals_end_the_watch() as ended:
            while not ended and (end is None or time.monotonic() < end):
                for _ in range(BATCH):
                    msg = link.recv(0.05)
                    if msg is None or ended:
                        break
                    view.take(msg)
                view.publish(state, time.time())
                if live is not None and time.monotonic() >= next_draw:
                    live.update(render(state), refresh=True)
                    next_draw = time.monotonic() + 0.25
    view.publish(state, time.time())
    if once:
        console.print(render(state))
    console.print(view.table())
    return 0 if sum(view.counts.values()) else 1


@contextlib.contextmanager
def _signals_end_the_watch():
    """SIGINT and SIGTERM end the watch by a flag (a non-empty list), checked between frames.

    Raised from a handler, the interrupt could land inside python-can's or rich's lock code
    and leave a lock held, so that the exit hangs; a flag lets the loop end where it chooses,
    and the table of what was seen is still printed. (Only the main thread may set handlers:
    a program that watches from another thread keeps its own.)
    """
    ended: list[int] = []
    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {s: signal.signal(s, lambda signum, _frame: ended.append(signum))
                    for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield ended
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _idle_experiment():
    from rig.config import load_experiment

    return load_experiment(None)


def add_subparser(subparsers) -> None:
    """Add `rig monitor` to the `rig` command's subparsers."""
    parser = subparsers.add_parser("monitor", help="watch a bus without running a controller")
    parser.add_argument("--rig", help="rig profile TOML")
    parser.add_argument("--duration", type=argument(CLI["duration"]))
    parser.add_argument("--once", action="store_true", help="print one snapshot and exit")
    parser.set_defaults(func=_cmd_monitor)


def _cmd_monitor(args) -> int:
    return monitor(load_rig(args.rig), duration_s=args.duration, once=args.once)
