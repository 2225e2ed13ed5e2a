"""Shared pieces of the fault-matrix tests (hil/faults.md): a faulty bus, runs, recorded flags.

Every fault test runs the whole host stack (`rig.host.run.Run`) against the in-process emulator on
python-can's virtual bus, in lockstep where it can, so "cycle k" is exact on both sides: the
host's cycle counter k (pre-roll included) is the index of the SYNC it sends, and the lockstep
emulator's clock at SYNC k is k·T. A fault scheduled at `at_s = k·T` therefore first affects
cycle k, and a trip's `cycle` in summary.json minus k is the reaction time in cycles.

Faults python-can's virtual bus cannot produce (a full transmit queue, bus-off, error frames,
a lost or corrupted host frame) are injected by `FaultyBus`, a real `can.BusABC` around the
host's bus, passed in through `RunRequest.bus_wrapper`.
"""

from __future__ import annotations

import errno
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from rig.host.run import Run, RunRequest
from rig.protocol import load_protocol
from rig.record.layout import CycleFlag
from test_run import sim_rig, sine

PROTOCOL = load_protocol()
SYNC_ID = PROTOCOL.sync.frame_id
COMMAND_ID = PROTOCOL.command.frame_id
FEEDBACK_ID = PROTOCOL.feedback.frame_id
AUX_ID = PROTOCOL.aux.frame_id
T = 0.001
# The cycle the fault tests inject at: well after the pre-roll (300 cycles) and the 0.5 s
# ramp-in, on the sine's way up.
K_INJECT = 1500


def realtime_rig_toml(name: str, channel: str, limits: str = "") -> str:
    """A rig profile for `rig run` in real time on a shared, loaded machine: deadline misses
    and missing feedback are counted, never a stop; a 5 s emulator watchdog. `limits` is more
    [limits] lines."""
    return f"""
name = "{name}"
[bus]
interface = "virtual"
channel = "{channel}"
[cycle]
max_consecutive_misses = 100000
max_misses_per_s = 100000
[limits]
feedback_missing_max = 100000
tracking_error_max_m = 0.25
{limits}
[emulator]
plant = "bench"
watchdog_s = 5.0
"""


class At:
    """Wraps a controller and calls `action()` in its step number `at` (1-based): a fault
    injected from inside the run at a known cycle (a signal, a helper's death, a hang)."""

    def __init__(self, inner, at: int, action: Callable[[], object]) -> None:
        self.inner, self.at, self.action, self.calls = inner, at, action, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self) -> None:
        self.inner.reset()

    def step(self, *args):
        self.calls += 1
        if self.calls == self.at:
            self.action()
        return self.inner.step(*args)


def at(k: int) -> float:
    """The emulator time of SYNC k in lockstep (k counted from the first SYNC)."""
    return k * T


def fault(kind: str, k: int = K_INJECT, **params: Any) -> dict[str, Any]:
    """A [[emulator.faults]] table starting at cycle k."""
    return {"kind": kind, "at_s": at(k), **params}


def faulty_rig(channel: str, faults: list[dict] | tuple = (), **tables: Any):
    """The test sim rig (test_run.sim_rig) with scheduled emulator faults."""
    if faults:
        tables["emulator"] = {**tables.get("emulator", {}), "faults": list(faults)}
    return sim_rig(channel, **tables)


def execute(tmp_path: Path, channel: str, faults=(), *, duration: float = 3.0,
            record: bool = False, lockstep: bool = True, experiment=None,
            wrap: Callable[[can.BusABC], can.BusABC] | None = None,
            controller: Callable[[Any], Any] | None = None, **tables: Any) -> tuple[dict, Run]:
    """Build and execute one run; `controller` wraps the run's controller (e.g. to stall)."""
    run = Run(RunRequest(rig=faulty_rig(channel, faults, **tables),
                         experiment=experiment or sine(duration), lockstep=lockstep,
                         out_dir=tmp_path / "run", record=record, quiet=True,
                         bus_wrapper=wrap))
    if controller is not None:
        run.controller = controller(run)
    return run.execute(), run


def trip(summary: dict, name_prefix: str) -> dict:
    """The (first) trip whose name starts with name_prefix."""
    for item in summary["safety"]["trips"]:
        if item["name"].startswith(name_prefix):
            return item
    raise AssertionError(f"no trip {name_prefix!r} in {summary['safety']['trips']}")


def assert_safe(run: Run) -> None:
    """The conditioner was left at 0 V and not enabled: the safe stop's whole point."""
    emulator = run.embedded.emulator
    assert emulator.valve_voltage == 0.0
    assert emulator.state_name in ("DISABLED", "FAULT")


def cycles(run: Run) -> np.ndarray:
    """The recorded cycle records (cycles.npy) of a run made with record=True."""
    return np.load(run.out_dir / "cycles.npy")


def flagged(records: np.ndarray, flag: CycleFlag) -> np.ndarray:
    """Cycle numbers (seq = k) whose flags carry `flag`."""
    return records["seq"][(records["flags"] & int(flag)) != 0]


def counters(summary: dict) -> dict[str, int]:
    """Every receive/transmit counter of a summary in one flat dict."""
    return {**summary["bus_counters"], "feedback_missing": summary["timing"]["feedback_missing"]}


def effect(summary: dict, baseline: dict) -> dict[str, int]:
    """Counters of a faulty run minus those of the same run without the fault.

    The difference is what the fault did, whatever the clean run counts on its own.
    """
    got, base = counters(summary), counters(baseline)
    return {key: got[key] - base[key] for key in got
            if got[key] != base[key] and key not in ("tx_frames", "rx_frames")}


@dataclass
class FaultyBus(can.BusABC):
    """A python-can bus around the host's bus that fails the way real interfaces do.

    Faults are keyed by the host's cycle k = the number of SYNCs sent before (the driver sends
    exactly one SYNC per cycle, pre-roll included), so they are as exact as the emulator's:

    - send_errors: {k: (errno, n)} — from cycle k the next n sends raise
      can.CanOperationError with that errno (ENOBUFS: transmit queue full; ENETDOWN: bus-off
      / interface down), as the socketcan interface does; n = -1: for ever.
    - error_frames: {k: n} — at cycle k, n error frames are queued ahead of the bus's own.
    - lose_tx: {k: ids} — at cycle k the frames with these ids are not delivered (lost).
    - corrupt_tx: {k: ids} — at cycle k the frames with these ids go out with a bad CRC.
    """

    inner: can.BusABC
    send_errors: dict[int, tuple[int, int]] = field(default_factory=dict)
    error_frames: dict[int, int] = field(default_factory=dict)
    lose_tx: dict[int, tuple[int, ...]] = field(default_factory=dict)
    corrupt_tx: dict[int, tuple[int, ...]] = field(default_factory=dict)
    raised: int = 0
    lost: int = 0
    corrupted: int = 0
    errors_queued: int = 0
    _syncs: int = 0
    _failing: tuple[int, int] | None = None
    _queue: list[can.Message] = field(default_factory=list)

    def __post_init__(self) -> None:
        super().__init__(channel=self.inner.channel_info)

    @property
    def cycle(self) -> int:
        """The host's current cycle (that of the last SYNC it tried to send)."""
        return self._syncs - 1

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == SYNC_ID:
            self._syncs += 1
            k = self.cycle
            if k in self.send_errors:
                self._failing = self.send_errors[k]
            if k in self.error_frames:
                for _ in range(self.error_frames[k]):
                    self._queue.append(can.Message(is_error_frame=True, arbitration_id=0x40,
                                                   dlc=8, data=bytes(8), check=False))
                    self.errors_queued += 1
        if self._failing is not None:
            code, left = self._failing
            if left != 0:
                self._failing = (code, left - 1) if left > 0 else self._failing
                self.raised += 1
                raise can.CanOperationError(f"Failed to transmit: {errno.errorcode[code]}",
                                            error_code=code)
            self._failing = None
        if msg.arbitration_id in self.lose_tx.get(self.cycle, ()):
            self.lost += 1
            return
        if msg.arbitration_id in self.corrupt_tx.get(self.cycle, ()):
            self.corrupted += 1
            data = bytearray(msg.data)
            data[-1] ^= 0xFF
            msg = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                              data=bytes(data))
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._queue:
            return self._queue.pop(0), True
        return self.inner.recv(timeout), True

    def shutdown(self) -> None:
        super().shutdown()  # the inner bus is shut down by its owner


def wrapper(**faults: Any) -> tuple[Callable[[can.BusABC], FaultyBus], list[FaultyBus]]:
    """A bus_wrapper for RunRequest and the list that will hold the FaultyBus it made."""
    made: list[FaultyBus] = []

    def wrap(bus: can.BusABC) -> FaultyBus:
        made.append(FaultyBus(bus, **faults))
        return made[-1]

    return wrap, made
