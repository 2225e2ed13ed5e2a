"""`rig check` against the emulator in real time: a healthy rig passes, each fault fails its line.

The checklist measures wall-time properties (latency, heartbeat), so these runs are real time
with a short window. The machine is shared: the latency and heartbeat limits below are wider
than the contract's (the CLI uses the contract's), wide enough that only the injected faults
can break them; every assertion is on which lines fail, not on a measured time.
"""

from __future__ import annotations

import functools
import os

import pytest

from rig.bench.check import (
    BUS,
    CLEAR,
    CONTRACT,
    FAIL,
    FRAMES,
    HEARTBEAT,
    ITEMS,
    LATENCY,
    PASS,
    POSITION,
    PROTOCOL,
    SKIP,
    WATCHDOG,
    CheckLimits,
    run_check,
)
from rig.config import parse_rig
from rig.protocol import default_dbc_path, load_protocol
from test_bench_support import rig_toml, run_cli, sim_rig

# Slow feedback is injected at 800 µs: always beyond 500 µs, whatever the machine does.
# Wide enough that a loaded shared machine cannot fail a line; the injected faults go past them.
LOOSE = CheckLimits(latency_p50_s=500e-6, latency_p99_s=0.05, answered_min=0.8,
                    heartbeat_gap_s=0.5, watchdog_margin_s=0.1)
WINDOW_S = 0.5
FAULTS = {
    "healthy": (None, set()),
    "no-heartbeat": ({"kind": "no_heartbeat"}, {HEARTBEAT}),
    "protocol": ({"kind": "wrong_protocol_version", "version": 7}, {PROTOCOL}),
    "crc": ({"kind": "corrupt_crc", "at_s": 0.45, "count": 5}, {FRAMES}),
    "slow-feedback": ({"kind": "slow_feedback", "latency_s": 0.0008}, {LATENCY}),
    "frozen-sensor": ({"kind": "freeze_sensor", "sensor": "position"}, {POSITION}),
    "no-watchdog": ({"kind": "disable_watchdog"}, {WATCHDOG}),
}


# Lines measured in wall time: on a loaded shared machine (other tenants, a parallel suite) a
# stall of the test process can fail them with no fault injected.
TIMING_LINES = {LATENCY, HEARTBEAT, WATCHDOG}
ATTEMPTS = 3


@functools.cache
def checked(name: str):
    """One check per injected fault, shared by the tests that look at it.

    The check measures in real time, so a stall of this process can fail a timing line that
    the fault did not touch; such a run is repeated (up to ATTEMPTS) before the report is
    judged. A report whose only unexpected failures are not timing lines is never repeated.
    """
    expected = FAULTS[name][1]
    for attempt in range(ATTEMPTS):
        channel = f"bench-check-{os.getpid()}-{name}-{attempt}"
        fault = FAULTS[name][0]
        report = run_check(sim_rig(channel), faults=[fault] if fault else None,
                           seconds=WINDOW_S, limits=LOOSE)
        unexpected = set(report.failed) ^ expected
        if not unexpected or not unexpected <= TIMING_LINES:
            return report
    return report


def test_healthy_rig_passes_every_line():
    report = checked("healthy")
    assert [row.item for row in report.rows] == list(ITEMS)
    assert report.failed == [], [r for r in report.rows if r.status != PASS]
    assert report.ok
    assert "WATCHDOG" in report.row(WATCHDOG).value  # STATUS named the cause
    assert report.row(CLEAR).value.endswith("DISABLED, NONE")
    assert report.figures["watchdog_trip_ms"] >= 19.0  # not before the 20 ms timeout
    assert report.figures["answered_fraction"] >= 0.9


@pytest.mark.parametrize("name", FAULTS)
def test_each_fault_fails_exactly_its_line(name):
    report = checked(name)
    assert set(report.failed) == FAULTS[name][1], report.rows
    for row in report.rows:
        assert bool(row.hint) == (row.status == FAIL)  # each failure says what to look at


def test_without_heartbeat_versions_come_from_config_replies():
    report = checked("no-heartbeat")
    assert report.row(PROTOCOL).value == f"{load_protocol().version} (CONFIG_REPLY)"
    assert "no STATUS" in report.row(WATCHDOG).value  # the FEEDBACK bits were enough


def test_disabled_watchdog_leaves_nothing_to_clear():
    assert checked("no-watchdog").row(CLEAR).status == SKIP


def test_a_bus_that_does_not_open_fails_the_first_line_and_measures_nothing():
    rig = parse_rig({"name": "nowhere", "bus": {"interface": "socketcan",
                                                "channel": "rig-no-such-can"}}, "<test>")
    report = run_check(rig, seconds=WINDOW_S)
    assert report.failed == [BUS]
    assert all(row.status == SKIP for row in report.rows[1:])
    assert len(report.rows) == len(ITEMS)


def test_cli_prints_the_table_and_exits_1_on_a_failure(channel, tmp_path, capsys):
    path = rig_toml(tmp_path / "rig.toml", channel,
                    '[[emulator.faults]]\nkind = "disable_watchdog"\n')
    assert run_cli(["check", "--rig", str(path), "--seconds", "0.3"]) == 1
    out = capsys.readouterr().out
    assert "watchdog trips" in out and "FAIL" in out
    assert "the watchdog does not trip" in out  # the hint line


def test_another_frame_contract_fails_its_line_and_enables_nothing(tmp_path):
    """The emulated conditioner built from a DBC whose valve scale is twice the host's: the
    contract line names both fingerprints, and the watchdog probe (which enables at 0 V) is
    not run, so the conditioner never leaves DISABLED."""
    shipped = default_dbc_path().read_text()
    other = tmp_path / "valve-x2.dbc"
    other.write_text(shipped.replace("(0.00075,0) [-24|24]", "(0.0015,0) [-24|24]"))
    rig = sim_rig(f"bench-check-{os.getpid()}-contract", emulator={"dbc": str(other)})
    report = run_check(rig, seconds=WINDOW_S, limits=LOOSE)
    unexpected = (set(report.failed) ^ {CONTRACT, WATCHDOG}) - TIMING_LINES
    assert not unexpected, report.rows
    row = report.row(CONTRACT)
    assert row.value == f"0x{load_protocol(other).fingerprint:08X} (CONFIG_REPLY)"
    assert row.limit.startswith(f"0x{load_protocol().fingerprint:08X} (")
    assert report.row(WATCHDOG).value == "not tested: the frame contracts differ"
    assert report.row(CLEAR).status == "SKIP"
    assert "watchdog_trip_ms" not in report.figures
