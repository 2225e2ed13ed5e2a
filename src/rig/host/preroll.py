"""Before the loop is enabled and after it stops: disabled cycles that look at the conditioner.

The pre-roll cycles at 0 V with enable off until the conditioner is seen (heartbeat, FEEDBACK
answering SYNC, protocol and contract, firmware, no latched fault), then says what, if
anything, forbids enabling. After the safe stop in lockstep the conditioner's time passes only
with cycles, so the wait for the STATUS that names a latched fault is cycles too. Both ask the
run's Pacing when a FEEDBACK is due, so they pace exactly like the enabled cycles of the mode.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from rig.config import RigProfile
from rig.host.client import ConditionerClient
from rig.host.outcome import StopKind, StopReason
from rig.host.pacing import Lockstep, Pacing
from rig.record.layout import CondState

# Lockstep: how long (conditioner time, i.e. cycles) to keep cycling disabled after the safe
# stop for the STATUS that names a latched fault (STATUS comes every 100 ms).
STATUS_WAIT_S = 0.15
# Lockstep over a bus: SYNCs in a row answered by nothing at all before the pre-roll gives up
# (each waits lockstep_timeout_s; a conditioner sends STATUS every 100 ms whatever it does).
PREROLL_SILENT_SYNCS = 3
# At least this long of disabled cycles, whatever the profile's preroll_s.
PREROLL_MIN_S = 0.25


@dataclass(frozen=True)
class PrerollCheck:
    """What the pre-roll holds the conditioner to: the profile's, and the operator's choice."""

    rig: RigProfile
    clear_fault: bool = False
    # The emulated conditioner's own DBC (its contract), None on a real bus.
    peer_dbc: object = None


def _one_cycle(driver: ConditionerClient, pacing: Pacing) -> bool:
    """SYNC, then wait for its FEEDBACK as the mode allows; True if it came."""
    pacing.wait()
    tick = pacing.tick(pacing.scheduler.cycle)
    driver.send_sync()
    return driver.wait_feedback(pacing.feedback_by(tick, driver.sync_sent_at))


def _over_silent_bus(pacing: Pacing) -> bool:
    """Lockstep over a bus: each unanswered SYNC costs a timeout, so silence is cut short."""
    return isinstance(pacing, Lockstep) and pacing.timeout_s > 0.0


def preroll(driver: ConditionerClient, pacing: Pacing, check: PrerollCheck,
            stop_requested: Callable[[], bool],
            on_heartbeat: Callable[[int], None]) -> StopReason | None:
    """Disabled cycles until the conditioner is seen, checked and fault-free; None if it may
    be enabled, else why not. `on_heartbeat(k)` is told each cycle a STATUS has been seen by
    (the heartbeat interlock's age counts from it)."""
    scheduler = pacing.scheduler
    clear_fault = check.clear_fault
    period = scheduler.period
    n = max(int(check.rig.cycle.preroll_s / period), int(PREROLL_MIN_S / period))
    cleared = False
    for _ in range(3 * n):
        k = scheduler.cycle
        got = _one_cycle(driver, pacing)
        if got and driver.heartbeats:
            on_heartbeat(k)
        if (_over_silent_bus(pacing) and driver.link.rx_frames == 0
                and k + 1 >= PREROLL_SILENT_SYNCS):
            driver.send_command(0.0, False)
            break  # nothing answers at all: say so now, not after 3·n lockstep timeouts
        clear = clear_fault and driver.fault and driver.heartbeats > 0 and not cleared
        driver.send_command(0.0, False, fault_clear=clear)
        cleared = cleared or clear
        if driver.heartbeats:
            driver.ask_fingerprint()
        scheduler.cycle = k + 1
        if stop_requested():
            return StopReason(StopKind.REQUEST, "stop requested")
        if driver.link.bus_down:
            return StopReason(StopKind.BUS, f"bus down: {driver.link.last_error}")
        if k + 1 >= n and driver.heartbeats > 0 and driver.feedback.count > 0 and (
                driver.probe.fingerprint is not None or driver.probe.refusal) and (
                not driver.fault or not clear_fault or cleared) and (
                not driver.fault or k + 1 >= 2 * n):
            break
    return conditioner_problem(driver, check)


def conditioner_problem(driver: ConditionerClient, check: PrerollCheck) -> StopReason | None:
    """Why the conditioner as seen so far may not be enabled (None: it may).

    Not seen at all, or a contract, protocol or firmware it cannot keep, is the pre-roll's
    finding (PREROLL); an e-stop or a latched fault is the conditioner's own (CONDITIONER).
    """
    rig = check.rig
    bus = rig.bus.describe()
    problem = None
    if driver.heartbeats == 0:
        problem = f"no conditioner heartbeat (STATUS) on {bus}"
    elif driver.feedback.count == 0:
        problem = f"no FEEDBACK answering SYNC on {bus}"
    elif driver.reported.protocol_version != driver.protocol.version:  # the host's DBC's
        problem = (f"conditioner speaks protocol {driver.reported.protocol_version}, rig needs "
                   f"{driver.protocol.version} (host DBC {driver.protocol.path})")
    elif (contract := driver.contract_problem(check.peer_dbc)) is not None:
        problem = contract
    elif driver.reported.firmware < rig.conditioner.firmware_min:
        fw = ".".join(map(str, driver.reported.firmware))
        need = ".".join(map(str, rig.conditioner.firmware_min))
        problem = f"conditioner firmware {fw} is older than {need}"
    if problem is not None:
        return StopReason(StopKind.PREROLL, problem)
    if driver.estop:
        return StopReason(StopKind.CONDITIONER, "conditioner e-stop is open")
    if driver.fault or driver.state == CondState.FAULT:
        hint = "" if check.clear_fault else " (check the bench, then --clear-fault)"
        return StopReason(StopKind.CONDITIONER,
                          f"conditioner fault {driver.fault_name} latched{hint}")
    return None


def await_status(driver: ConditionerClient, pacing: Pacing) -> None:
    """Lockstep: cycle on, disabled at 0 V, until a STATUS names the latched fault.

    In real time the host listens 150 ms after the safe stop for it; in lockstep the
    conditioner's time passes only with cycles, so the same wait is STATUS_WAIT_S of them.
    """
    seen = driver.heartbeats
    for _ in range(math.ceil(STATUS_WAIT_S / pacing.scheduler.period)):
        got = _one_cycle(driver, pacing)
        driver.send_command(0.0, False)
        if driver.heartbeats != seen or not got or driver.link.bus_down:
            break
    driver.drain(0.0)
