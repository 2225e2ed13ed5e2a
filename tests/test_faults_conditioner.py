"""Fault matrix (hil/faults.md), the conditioner: heartbeat lost, e-stop, latched faults
(sensor range, supply), lost commands and a host that stops (the conditioner's watchdog).

Lockstep runs give exact cycles; the two real-time tests are about time (a host that is gone
or hung), and assert only what no scheduling noise can change.
"""

from __future__ import annotations

import time

import can
import pytest

from rig.emulator import Emulator, EmulatorConfig
from rig.host.bus import Link
from rig.host.client import ConditionerClient
from rig.protocol import default_dbc_path, load_protocol
from test_emulator_support import ManualClock
from test_faults_support import (
    COMMAND_ID,
    K_INJECT,
    At,
    T,
    assert_safe,
    execute,
    fault,
    trip,
    wrapper,
)
from test_run import sine

WATCHDOG_CYCLES = 20  # the emulator's watchdog_s (20 ms) in periods


def test_heartbeat_lost_stops_within_the_timeout(tmp_path, channel):
    summary, run = execute(tmp_path, channel, [fault("no_heartbeat", count=1000)])
    item = trip(summary, "conditioner heartbeat lost")
    # The last STATUS was read at K - 100 (STATUS every 100 ms); the trip comes when its age
    # exceeds heartbeat_timeout_s = 0.35 s, i.e. 350 periods (351 if the product rounds down).
    assert item["cycle"] - (K_INJECT - 100) in (350, 351)
    assert item["action"] == "stop"
    assert_safe(run)


def test_estop_stops_in_the_cycle_it_is_reported(tmp_path, channel):
    summary, run = execute(tmp_path, channel, [fault("estop", duration_s=1.0)])
    assert summary["exit"] == "stopped: conditioner e-stop open at t=1.200 s"
    assert trip(summary, "conditioner e-stop")["cycle"] == K_INJECT
    assert summary["cycles"] == K_INJECT - 300 + 1  # enabled from cycle 300 to K
    emulator = run.embedded.emulator
    assert emulator.fault_name == "ESTOP" and emulator.valve_voltage == 0.0


@pytest.mark.parametrize(("kind", "code"), [("sensor_out_of_range", "SENSOR_RANGE"),
                                            ("supply_loss", "SUPPLY_LOW")])
def test_latched_conditioner_fault_stops_in_the_same_cycle_and_is_named(tmp_path, channel,
                                                                        kind, code):
    summary, run = execute(tmp_path, channel, [fault(kind, duration_s=1.0)])
    item = trip(summary, "conditioner fault")
    assert item["cycle"] == K_INJECT
    # Named from STATUS even in lockstep (the host cycles on, disabled, until it comes).
    assert summary["exit"] == f"stopped: conditioner fault {code} latched at t=1.200 s"
    assert summary["conditioner"]["fault"] == code
    assert run.embedded.emulator.fault_name == code
    assert_safe(run)


def test_supply_loss_trips_the_hosts_own_supply_interlock(tmp_path, channel):
    # The conditioner's own SUPPLY_LOW check off (supply_min_Pa = 0): the host's second line
    # reads the supply from AUX (every 10 ms) against the profile's limit.
    summary, run = execute(tmp_path, channel, [fault("supply_loss", duration_s=1.0)],
                           emulator={"supply_min_Pa": 0.0},
                           limits={"supply_min_pa": {"value": 8.0e6, "action": "stop"}})
    item = trip(summary, "supply pressure low")
    assert 0 <= item["cycle"] - K_INJECT <= 10
    assert item["value"] < 8.0e6
    assert run.embedded.emulator.fault_name == "NONE"
    assert_safe(run)


def test_lost_commands_trip_the_conditioner_watchdog(tmp_path, channel):
    lost = range(K_INJECT, K_INJECT + WATCHDOG_CYCLES + 1)
    wrap, made = wrapper(lose_tx={k: (COMMAND_ID,) for k in lost})
    summary, run = execute(tmp_path, channel, wrap=wrap)
    # Last command applied in cycle K-1; the watchdog trips 20 ms later and FEEDBACK of
    # SYNC K+20 carries the fault bit.
    assert trip(summary, "conditioner fault")["cycle"] == K_INJECT + WATCHDOG_CYCLES
    assert summary["exit"].startswith("stopped: conditioner fault WATCHDOG latched")
    emulator = run.embedded.emulator
    assert emulator.watchdog_trips == 1 and emulator.valve_voltage == 0.0
    assert made[0].lost == WATCHDOG_CYCLES + 1


def test_wrong_protocol_version_is_refused_before_enabling(tmp_path, channel):
    summary, run = execute(tmp_path, channel,
                           [fault("wrong_protocol_version", k=0, version=7)])
    assert summary["exit"] == ("stopped: conditioner speaks protocol 7, rig needs 2 "
                               f"(host DBC {default_dbc_path()})")
    assert summary["cycles"] == 0
    assert run.embedded.emulator.state_name == "DISABLED"


def test_a_conditioner_that_does_not_report_its_contract_is_refused(tmp_path, channel):
    """Every CONFIG_REQ lost (as with a firmware that ignores CONTRACT_FINGERPRINT): the
    contract cannot be checked, so the pre-roll refuses to enable, naming the host's."""
    config_req = load_protocol().config_req.frame_id
    wrap, made = wrapper(lose_tx={k: (config_req,) for k in range(3000)})
    summary, run = execute(tmp_path, channel, wrap=wrap)
    fp = f"0x{load_protocol().fingerprint:08X}"
    assert summary["exit"] == (
        "stopped: conditioner does not report its frame contract fingerprint "
        f"(CONTRACT_FINGERPRINT: no CONFIG_REPLY); host DBC {default_dbc_path()} has "
        f"fingerprint {fp}: refused before enabling")
    assert summary["cycles"] == 0 and made[0].lost >= 1  # it was asked
    assert run.embedded.emulator.state_name == "DISABLED"
    assert run.embedded.emulator.config_requests == 0


def test_a_host_that_stops_is_caught_by_the_watchdog_within_its_timeout():
    """SIGKILL of the host, on the conditioner's side: the frames stop mid-run.

    The emulator in real-time mode on a clock the test moves 1 ms per cycle (its thread would
    do the same, woken by its receive timeouts), the real driver as the host. The two-process
    version (a SIGKILLed `rig run` on vcan) is tests/vcan/test_vcan_two_process.py.
    """
    clock = ManualClock()
    channel = f"faults-watchdog-{id(clock)}"
    host_bus = can.Bus(interface="virtual", channel=channel)
    emu_bus = can.Bus(interface="virtual", channel=channel)
    try:
        emulator = Emulator(emu_bus, EmulatorConfig(mode="realtime", plant="bench"), clock=clock)
        host = ConditionerClient(Link(host_bus), load_protocol(), pump=emulator.serve_pending,
                           clock=clock)
        for k in range(200):  # enabled, commanding a small voltage
            clock.t += T
            host.send_sync()
            assert host.wait_feedback(clock())
            host.send_command(0.5, enable=k >= 10)
        assert emulator.state_name == "ENABLED"
        assert emulator.valve_voltage == pytest.approx(0.5, abs=1e-3)  # one D/A code
        killed_at = clock()
        silent_cycles = 0
        while emulator.fault_name == "NONE" and silent_cycles < 100:
            clock.t += T  # the host is gone: nothing more on the bus
            emulator.serve_pending()
            silent_cycles += 1
        assert emulator.fault_name == "WATCHDOG"
        assert silent_cycles == WATCHDOG_CYCLES  # tripped within the 20 ms timeout, not before
        trip_time, name = emulator.fault_history[-1]
        assert name == "WATCHDOG"
        assert trip_time == pytest.approx(killed_at - emulator.stepper.t0 + 0.020, abs=1e-9)
        assert emulator.valve_voltage == 0.0 and emulator.state_name == "FAULT"
    finally:
        host_bus.shutdown()
        emu_bus.shutdown()


def test_a_hung_host_is_stopped_by_the_watchdog_and_then_stops_itself(tmp_path, channel):
    # Real time, the emulator in its own thread: the host blocks 80 ms inside one cycle.
    summary, run = execute(
        tmp_path, channel, lockstep=False, experiment=sine(2.0),
        controller=lambda r: At(r.controller, 400, lambda: time.sleep(0.080)),  # SIGSTOP-like
        cycle={"max_consecutive_misses": 1000, "max_misses_per_s": 1000},
        limits={"feedback_missing_max": 1000, "tracking_error_max_m": 1.0})
    emulator = run.embedded.emulator
    assert emulator.watchdog_trips >= 1
    assert "WATCHDOG" in [name for _, name in emulator.fault_history]
    # Back from the hang, the host reads the fault bit and stops safely.
    assert summary["exit"].startswith("stopped: conditioner fault")
    assert summary["timing"]["deadline_misses"] >= 1
    assert emulator.valve_voltage == 0.0
