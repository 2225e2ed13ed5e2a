"""One connection to the conditioner for a bench command, on the host's stack (HostStack).

`rig run` owns the bus for an experiment. The bench commands (check, calibrate, config, and the
look at the piston before a move) need the same bus, the same in-process emulator on a simulated
rig and the same driver, but paced by hand: a second of disabled cycles, a configuration
request, a deliberate silence for the watchdog. A session gives them exactly that; whatever
happens inside it, leaving it sends the safe stop (0 V, enable off) as the last frames.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import can

from rig.config import RigProfile, parse_experiment
from rig.host.client import ConditionerClient
from rig.host.embedded import EmbeddedRig
from rig.host.scheduler import Scheduler
from rig.host.stack import HostStack
from rig.protocol import CounterCheck, CrcError, DlcError, load_protocol

# A bench session never stops on missed deadlines: it measures them (the check reports latency).
_NO_LIMIT = 10**9
# Operations of CONFIG_REQ.Op in the DBC.
READ, WRITE = 0, 1
CONFIG_TIMEOUT_S = 0.05  # the contract allows 10 ms; a loaded host gets some slack


def with_faults(rig: RigProfile, faults: Sequence[dict[str, Any]] | None) -> RigProfile:
    """The profile with `faults` appended to its [emulator] faults (validated by the emulator)."""
    if not faults:
        return rig
    table = dict(rig.emulator or {})
    table["faults"] = [*table.get("faults", []), *faults]
    return dataclasses.replace(rig, emulator=table)


class BenchSession:
    """Open with `with BenchSession(rig) as s:`; drive with `cycle()`; leave with the safe stop.

    lockstep applies to the embedded emulator only (it is then served after each send, one
    deterministic thread); on a real bus, and for anything measured in wall time, it is False.
    """

    def __init__(self, rig: RigProfile, *, lockstep: bool = False,
                 faults: Sequence[dict[str, Any]] | None = None) -> None:
        self.rig = with_faults(rig, faults)
        self.lockstep = lockstep and self.rig.emulated
        self.embedded = None
        if self.rig.emulated:
            experiment = parse_experiment({"name": "bench"}, "<bench session>")
            self.embedded = EmbeddedRig.from_profile(self.rig, experiment, self.lockstep)
        self.protocol = p = load_protocol(self.rig.dbc_file)
        self._diag_id = p.diag.frame_id
        self.diag_frames = 0
        # The conditioner's own rolling counters, checked here by each codec's counter index
        # (the driver's check reads the last signal, which in STATUS is WatchdogTrips).
        self._slow = {c.frame_id: (c.decode, c.counter_index, CounterCheck(c.name))
                      for c in (p.aux, p.status, p.diag, p.config_reply)}
        self.slow_counter_errors = 0
        self.cycles_run = 0
        self.last_latency = -1.0
        self._host: HostStack | None = None
        self.driver: ConditionerClient
        self.scheduler: Scheduler

    # ------------------------------------------------------------------ context
    def __enter__(self) -> BenchSession:
        host = HostStack(self.rig, lockstep=self.lockstep, embedded=self.embedded,
                         protocol=self.protocol, tap=self._tap,
                         misses=("skip", _NO_LIMIT, _NO_LIMIT)).__enter__()
        self._host = host
        self.driver = host.driver
        self.scheduler = host.scheduler
        self.scheduler.start()
        return self

    def __exit__(self, *exc: object) -> None:
        """The safe stop as the last frames, then the stack closed (HostStack's exit)."""
        host, self._host = self._host, None
        if host is not None:
            host.close()

    @property
    def emulator(self):
        """The in-process emulator on a simulated rig (None on a real bus)."""
        return self.embedded.emulator if self.embedded is not None else None

    def _tap(self, message: can.Message, is_rx: bool) -> None:
        """Sees every frame: counts DIAGs and checks the slow frames' rolling counters."""
        if not is_rx or message.is_error_frame:
            return
        fid = message.arbitration_id
        if fid == self._diag_id:
            self.diag_frames += 1
        slow = self._slow.get(fid)
        if slow is None:
            return
        decode, index, check = slow
        try:
            values = decode(message.data)
        except (CrcError, DlcError):
            return  # counted by the driver
        if check.check(values[index]):
            self.slow_counter_errors += 1

    # ------------------------------------------------------------------ cycles
    @property
    def period(self) -> float:
        return self.scheduler.period

    def now(self) -> float:
        """Session time [s]: wall time, or in lockstep the cycles run (the emulator's clock)."""
        return self.cycles_run * self.period if self.lockstep else time.monotonic()

    def cycle(self, voltage: float = 0.0, enable: bool = False, fault_clear: bool = False,
              command: bool = True, wait_s: float | None = None) -> bool:
        """One paced cycle: SYNC, wait for its FEEDBACK, then COMMAND unless `command` is False.

        wait_s is how long after the tick a FEEDBACK still counts (default: the profile's
        feedback deadline); `last_latency` is SYNC sent → FEEDBACK received, or −1 if none came.
        """
        sch = self.scheduler
        drv = self.driver
        sch.wait()
        tick = sch.tick_time(sch.cycle)
        drv.send_sync()
        if self.lockstep:
            deadline = time.monotonic()
        else:
            deadline = tick + (wait_s if wait_s is not None else self.rig.cycle.feedback_deadline_s)
        got = drv.wait_feedback(deadline)
        self.last_latency = drv.feedback.time - drv.sync_sent_at if got else -1.0
        if command:
            drv.send_command(voltage, enable, fault_clear)
        sch.finish(0.0, self.last_latency, 0.0, 0.0)
        self.cycles_run += 1
        return got

    def idle(self, seconds: float, **kwargs: Any) -> int:
        """Disabled cycles (0 V) for `seconds`; returns how many FEEDBACKs answered."""
        answered = 0
        for _ in range(max(1, round(seconds / self.period))):
            answered += self.cycle(**kwargs)
        return answered

    # ------------------------------------------------------------------ configuration
    def config(self, op: int, param: int, value: int = 0,
               timeout: float = CONFIG_TIMEOUT_S) -> tuple[int, tuple[int, int, int, int] | None]:
        """Send one CONFIG_REQ; (the counter it carried, the first CONFIG_REPLY or None)."""
        drv = self.driver
        counter = drv.send_config(op, param, value)
        deadline = time.monotonic() + timeout
        while drv.reported.config_reply is None:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or drv.link.bus_down:
                break
            drv.drain(0.0 if self.lockstep else min(remaining, 0.001))
        return counter, drv.reported.config_reply
