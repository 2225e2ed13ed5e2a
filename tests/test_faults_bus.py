"""Fault matrix (hil/faults.md), the interface: a full transmit queue (ENOBUFS), bus-off and
error frames, an interface that goes down.

python-can's virtual bus produces none of these, so `FaultyBus` (a real can.BusABC around the
host's bus, through RunRequest.bus_wrapper) raises what socketcan raises and queues what it
delivers: can.CanOperationError with error_code ENOBUFS / ENETDOWN, error frames.
"""

from __future__ import annotations

import errno
import time

import pytest

from test_faults_support import K_INJECT, assert_safe, effect, execute, fault, trip, wrapper
from test_run import sine

LIMIT = 20  # feedback_missing_max of the sim rig


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    summary, _ = execute(tmp_path_factory.mktemp("baseline"), "faults-bus-baseline")
    assert summary["exit"] == "completed"
    return summary


def test_a_short_enobufs_burst_is_counted_and_absorbed(tmp_path, channel, baseline):
    # 8 refused sends from cycle K: SYNC and COMMAND of cycles K..K+3.
    wrap, made = wrapper(send_errors={K_INJECT: (errno.ENOBUFS, 8)})
    summary, run = execute(tmp_path, channel, wrap=wrap)
    assert summary["exit"] == "completed"
    assert made[0].raised == 8
    # Four SYNCs never left: four missing periods; four commands lost: the D/A held its value
    # (far inside the 20 ms watchdog).
    assert effect(summary, baseline) == {"tx_errors": 8, "tx_buffer_full": 8,
                                         "feedback_missing": 4}
    assert run.embedded.emulator.watchdog_trips == 0


def test_a_full_transmit_queue_for_good_stops_at_the_feedback_limit(tmp_path, channel):
    wrap, made = wrapper(send_errors={K_INJECT: (errno.ENOBUFS, -1)})
    summary, _ = execute(tmp_path, channel, wrap=wrap)
    assert trip(summary, "feedback missing")["cycle"] == K_INJECT + LIMIT
    # The 21 cycles' SYNC and COMMAND, then the safe stop's frames: all refused, all counted.
    assert summary["bus_counters"]["tx_buffer_full"] == made[0].raised
    assert made[0].raised == 2 * (LIMIT + 1) + 6
    # In lockstep the emulator's time stands still without frames; what happens to the valve
    # then is the watchdog's job, shown in real time below.


def test_bus_off_in_real_time_ends_at_zero_volts_through_the_watchdog(tmp_path, channel):
    # Bus-off as socketcan shows it: an error frame (CAN_ERR_BUSOFF, id 0x40), then every
    # send refused. The host stops on the feedback limit; its 0 V frames cannot leave either,
    # so the conditioner's watchdog takes the valve to 0 V 20 ms after the last command.
    wrap, made = wrapper(error_frames={400: 1}, send_errors={400: (errno.ENOBUFS, -1)})
    summary, run = execute(
        tmp_path, channel, lockstep=False, experiment=sine(1.5), wrap=wrap,
        cycle={"max_consecutive_misses": 1000, "max_misses_per_s": 1000},
        limits={"feedback_missing_max": 5, "tracking_error_max_m": 1.0})
    assert summary["exit"].startswith("stopped: feedback missing (periods)")
    assert summary["bus_counters"]["error_frames"] == 1
    assert summary["bus_counters"]["tx_buffer_full"] == made[0].raised > 0
    emulator = run.embedded.emulator
    # The embedded emulator is served by the host's sends; with none getting through it sees
    # the passing time only when served again. Serve it after more than its watchdog timeout:
    # it integrates up to the watchdog instant, trips there, and holds 0 V.
    time.sleep(emulator.watchdog_s + 0.01)
    emulator.catch_up()
    assert emulator.fault_name == "WATCHDOG" and emulator.watchdog_trips == 1
    assert emulator.valve_voltage == 0.0


def test_interface_down_stops_in_the_same_cycle(tmp_path, channel):
    wrap, _ = wrapper(send_errors={K_INJECT: (errno.ENETDOWN, 1)})
    summary, run = execute(tmp_path, channel, wrap=wrap)
    assert summary["exit"].startswith("stopped: bus down: Failed to transmit: ENETDOWN")
    assert summary["cycles"] == K_INJECT - 300 + 1  # cycle K was the last one
    assert summary["bus_counters"]["tx_errors"] == 1
    assert_safe(run)  # the safe stop's frames went out: only one send was refused


def test_error_frames_are_counted_and_the_run_goes_on(tmp_path, channel, baseline):
    wrap, made = wrapper(error_frames={K_INJECT: 3, K_INJECT + 500: 2})
    summary, _ = execute(tmp_path, channel, wrap=wrap)
    assert summary["exit"] == "completed"
    assert made[0].errors_queued == 5
    assert summary["bus_counters"]["error_frames"] == 5


def test_error_frames_do_not_cost_the_cycles_feedback(tmp_path, channel, baseline):
    wrap, _ = wrapper(error_frames={K_INJECT: 3})
    summary, _ = execute(tmp_path, channel, wrap=wrap)
    assert effect(summary, baseline) == {"error_frames": 3}


def test_bus_off_of_the_conditioner_is_a_feedback_loss(tmp_path, channel):
    # The conditioner's controller goes bus-off: nothing from it any more.
    summary, run = execute(tmp_path, channel, [fault("silent", duration_s=5.0)])
    assert trip(summary, "feedback missing")["cycle"] == K_INJECT + LIMIT
    assert_safe(run)
