"""Fault matrix (hil/faults.md), the per-cycle stream: FEEDBACK lost, delayed, duplicated,
reordered or corrupted; CRC errors and counter jumps on the frames of either side.

Lockstep runs on the in-process emulator: a fault scheduled at cycle K first affects cycle K,
so every reaction time below is exact in cycles. Counts are taken as the difference to the
same run without the fault (`effect`), which is what the fault did.
"""

from __future__ import annotations

import pytest

from rig.host.client import SAFE_STOP_FRAMES
from rig.record.layout import CycleFlag
from test_faults_support import (
    COMMAND_ID,
    K_INJECT,
    SYNC_ID,
    assert_safe,
    cycles,
    effect,
    execute,
    fault,
    flagged,
    trip,
    wrapper,
)

LIMIT = 20  # the sim rig's feedback_missing_max (periods in a row without feedback)
ERROR_LIMIT = 10  # the emulator's error_limit (bad host frames within 1 s)


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    """The same 3 s lockstep run with no fault: what the counters read on their own."""
    summary, _ = execute(tmp_path_factory.mktemp("baseline"), "faults-feedback-baseline")
    assert summary["exit"] == "completed"
    return summary


@pytest.mark.parametrize(
    ("kind", "expected"),
    [
        # Lost: each a missing period, predicted by the estimator.
        ("drop_feedback", {"feedback_missing": 5}),
        # Delayed past its deadline: missing in its own cycle, then discarded as stale.
        ("delay_feedback", {"feedback_missing": 5, "stale_feedback": 5}),
        # Duplicated: the copy arrives in the next cycle and is discarded as stale.
        ("duplicate_feedback", {"stale_feedback": 5}),
        # Reordered (k held back, sent after k+1): k is missing in its cycle, stale after.
        ("reorder_feedback", {"feedback_missing": 5, "stale_feedback": 5}),
        # Bad CRC: discarded and counted, the period is a missing one.
        ("corrupt_crc", {"feedback_missing": 5, "crc_errors": 5}),
    ],
)
def test_feedback_bursts_below_the_limit_are_absorbed_and_counted(tmp_path, channel, baseline,
                                                                  kind, expected):
    summary, run = execute(tmp_path, channel, [fault(kind, count=5)])
    assert summary["exit"] == "completed"
    assert summary["safety"]["trips"] == []
    assert effect(summary, baseline) == expected
    # Every counted frame was an effect of the injection.
    emulator = run.embedded.emulator
    assert kind not in emulator.active_faults


def test_feedback_loss_beyond_the_limit_stops_at_limit_plus_one(tmp_path, channel):
    summary, run = execute(tmp_path, channel, [fault("drop_feedback", count=10_000)],
                           record=True)
    assert summary["exit"].startswith("stopped: feedback missing (periods)")
    item = trip(summary, "feedback missing")
    assert item["cycle"] - K_INJECT == LIMIT  # cycles K .. K+20 missing: the 21st stops
    assert item["action"] == "stop"
    records = cycles(run)
    missing = flagged(records, CycleFlag.FEEDBACK_MISSING)
    assert list(missing) == list(range(K_INJECT, K_INJECT + LIMIT + 1))
    assert list(flagged(records, CycleFlag.INTERLOCK)) == [K_INJECT + LIMIT]
    assert records["u"][-1] == 0.0  # the stopping cycle already commanded 0 V
    assert_safe(run)


def test_feedback_loss_with_action_indicate_reports_and_goes_on(tmp_path, channel):
    summary, _ = execute(tmp_path, channel, [fault("drop_feedback", count=30)],
                         limits={"feedback_missing_max": {"value": 20, "action": "indicate"}})
    assert summary["exit"] == "completed"
    item = trip(summary, "feedback missing")
    assert item["action"] == "indicate" and item["cycle"] == K_INJECT + LIMIT
    assert summary["timing"]["feedback_missing"] == 30


def test_corrupted_feedback_storm_is_a_feedback_loss(tmp_path, channel):
    summary, run = execute(tmp_path, channel, [fault("corrupt_crc", count=10_000)])
    assert trip(summary, "feedback missing")["cycle"] - K_INJECT == LIMIT
    # The 21 cycles' FEEDBACK and the answers to the safe stop's SYNCs, all corrupted.
    assert summary["bus_counters"]["crc_errors"] == LIMIT + 1 + SAFE_STOP_FRAMES
    assert_safe(run)


def test_delayed_feedback_storm_is_a_feedback_loss(tmp_path, channel):
    summary, run = execute(tmp_path, channel, [fault("delay_feedback", count=10_000)])
    assert trip(summary, "feedback missing")["cycle"] - K_INJECT == LIMIT
    assert_safe(run)


def test_corrupted_status_frames_are_a_lost_heartbeat(tmp_path, channel):
    # STATUS every 100 ms; five corrupted in a row leave the host 500 ms without a heartbeat.
    summary, run = execute(tmp_path, channel,
                           [fault("corrupt_crc", count=5, frames=["STATUS"])])
    item = trip(summary, "conditioner heartbeat lost")
    # The last good STATUS came at K - 100; the interlock trips when its age exceeds 0.35 s.
    assert item["cycle"] - (K_INJECT - 100) in (350, 351)
    assert summary["bus_counters"]["crc_errors"] >= 3
    assert_safe(run)


def test_counter_jump_on_a_slow_frame_is_counted_once(tmp_path, channel, baseline):
    # Five AUX frames in a row fail their CRC: the next good one jumps the counter by 5.
    summary, _ = execute(tmp_path, channel, [fault("corrupt_crc", count=5, frames=["AUX"])])
    assert summary["exit"] == "completed"
    assert effect(summary, baseline) == {"crc_errors": 5, "counter_errors": 1}


def test_a_clean_run_counts_no_counter_errors(baseline):
    assert baseline["bus_counters"]["counter_errors"] == 0
    assert baseline["bus_counters"]["crc_errors"] == 0
    assert baseline["timing"]["feedback_missing"] == 0


def test_a_clean_run_counts_no_stale_feedback(baseline):
    assert baseline["bus_counters"]["stale_feedback"] == 0


def test_lost_syncs_jump_the_conditioners_counter_and_latch_counter_errors(tmp_path, channel):
    # A SYNC lost on the bus every 10th cycle: each is a missing FEEDBACK for the host (a
    # burst of one, absorbed) and a counter jump for the conditioner; the 10th within 1 s
    # latches COUNTER_ERRORS, whose fault bit stops the host in the next cycle.
    lost = [K_INJECT + 10 * i for i in range(ERROR_LIMIT)]
    wrap, made = wrapper(lose_tx={k: (SYNC_ID,) for k in lost})
    summary, run = execute(tmp_path, channel, wrap=wrap)
    assert made[0].lost == ERROR_LIMIT
    assert summary["exit"] == "stopped: conditioner fault COUNTER_ERRORS latched at t=1.291 s"
    assert trip(summary, "conditioner fault")["cycle"] == lost[-1] + 1
    assert run.embedded.emulator.counter_errors == ERROR_LIMIT
    assert_safe(run)


def test_corrupted_commands_latch_crc_errors_at_the_limit(tmp_path, channel):
    bad = [K_INJECT + 10 * i for i in range(ERROR_LIMIT)]
    wrap, made = wrapper(corrupt_tx={k: (COMMAND_ID,) for k in bad})
    summary, run = execute(tmp_path, channel, wrap=wrap)
    assert made[0].corrupted == ERROR_LIMIT
    assert "CRC_ERRORS" in summary["exit"]
    assert trip(summary, "conditioner fault")["cycle"] == bad[-1] + 1
    assert run.embedded.emulator.crc_errors == ERROR_LIMIT
    assert_safe(run)


def test_corrupted_commands_below_the_limit_are_absorbed(tmp_path, channel):
    wrap, _ = wrapper(corrupt_tx={K_INJECT + 10 * i: (COMMAND_ID,)
                                  for i in range(ERROR_LIMIT - 1)})
    summary, run = execute(tmp_path, channel, wrap=wrap)
    assert summary["exit"] == "completed"
    assert run.embedded.emulator.crc_errors == ERROR_LIMIT - 1
    assert summary["conditioner"]["crc_errors_seen"] == ERROR_LIMIT - 1  # DIAG told the host
