"""The dashboard: state from plain records, render to text, the live loop with keys on a pty."""

from __future__ import annotations

import io
import os
import re
import threading
import time

import numpy as np
import pytest
from rich.console import Console

from rig.dashboard import DashboardState, render, run_dashboard, sparkline, voltage_bar
from rig.record.control import RunControl, RunState, StopSource
from rig.record.layout import CYCLE_DTYPE, CondState, make_cycle_records
from rig.record.ring import Ring

META = {
    "experiment": "step-60mm",
    "controller": "ABSMC",
    "trajectory": {"kind": "step", "amplitude_m": 0.06},
    "duration_s": 10.0,
    "policy": "skip",
    "bus": {"interface": "virtual", "channel": "rig0", "bitrate": 1_000_000},
    "last_trip": {"cause": "watchdog expired (no command for 20 ms)"},
}


def records(n: int = 2000, **overrides) -> np.ndarray:
    """n cycles at 1 kHz holding 60 mm with a 0.5 mm error, 7.5 V, known timing numbers."""
    rows = []
    for i in range(n):
        row = {
            "seq": i,
            "t": i * 1e-3,
            "xd": 0.060,
            "y": 0.0595,
            "u": 7.5,
            "u_raw": 7.5,
            "pA": 62e5,
            "pB": 31e5,
            "PL": 31e5,
            "F_hat": 123.4,
            "sigma": 0.002,
            "lateness": (i % 100) * 1e-6,  # p50 49.5 µs, max 99 µs
            "fb_latency": 180e-6,
            "compute": 12e-6,
            "cmd_offset": 250e-6,
            "cond_state": int(CondState.ENABLED),
            "tx_frames": 2 * i,
            "rx_frames": 3 * i,
            "crc_errors": 4,
            "counter_errors": 5,
            "error_frames": 6,
            "deadline_misses": 7,
            "longest_miss_streak": 3,
        }
        row.update(overrides)
        rows.append(row)
    return make_cycle_records(rows)


def text_of(state: DashboardState) -> str:
    console = Console(record=True, width=120, file=io.StringIO())
    console.print(render(state))
    return console.export_text()


def test_render_shows_the_known_values():
    state = DashboardState.from_records(records(), run_state="RUNNING", meta=META)
    text = text_of(state)
    assert "60.000 mm" in text and "59.500 mm" in text and "+0.500 mm" in text
    assert "+7.50 V" in text
    assert "62.00 bar" in text and "31.00 bar" in text
    assert "+123.4 m/s³" in text
    lateness = next(line for line in text.splitlines() if "lateness" in line)
    assert "49.5" in lateness and "98.0" in lateness and "99.0" in lateness
    assert "180.0" in next(line for line in text.splitlines() if "feedback" in line)
    assert "misses 7" in text and "streak 3" in text and "policy skip" in text
    assert "RUNNING" in text and "ENABLED" in text and "step-60mm" in text and "ABSMC" in text
    assert "t 2.0 / 10.0 s" in text
    assert "virtual rig0 1 Mbit/s" in text
    assert "watchdog expired" in text
    assert "WARNING" not in text


def test_render_shows_fault_and_the_counter_rates():
    state = DashboardState.from_records(
        records(cond_state=int(CondState.FAULT), cond_fault=9, trips=1), run_state="STOPPING"
    )
    text = text_of(state)
    assert "FAULT" in text and "(fault 9)" in text and "STOPPING" in text
    # tx counter rises 2 per 1 ms cycle, rx 3: 2000 and 3000 frames per second
    assert re.search(r"tx frames/s\s+2000\s", text)
    assert re.search(r"rx frames/s\s+3000\s", text)
    assert re.search(r"CRC errors\s+4\s", text) and re.search(r"error frames\s+6\s", text)


def test_a_reader_that_fell_behind_is_warned_about():
    state = DashboardState.from_records(records(100), lost=250)
    text = text_of(state)
    assert "WARNING" in text and "250 records lost" in text


def test_indices_accumulate_over_all_records_seen():
    state = DashboardState()
    state.update(records(10, y=0.059))  # |e| = 1 mm
    state.update(records(30, y=0.063), lost=0)  # |e| = 3 mm
    assert state.max_abs_error == pytest.approx(0.003)
    assert state.mean_abs_error == pytest.approx((10 * 0.001 + 30 * 0.003) / 40)
    text = text_of(state)
    assert "M_e       3.000 mm" in text and "μ_e       2.500 mm" in text


def test_saturation_share_and_window():
    state = DashboardState(window_s=1.0)
    state.update(records(3000, sat=0))
    state.update(make_cycle_records([{"seq": 3000 + i, "t": 3.0 + i * 1e-3, "sat": 1,
                                      "xd": 0.0, "y": 0.0} for i in range(1000)]))  # fmt: skip
    assert state.saturation_share == pytest.approx(0.25)
    assert state.window_saturation_share == pytest.approx(1.0, abs=2e-3)
    assert state.window["t"][0] >= state.window["t"][-1] - 1.0


def test_monitor_records_with_unknown_fields_render():
    # what rig monitor can decode from a bus: no controller internals, no timing
    state = DashboardState.from_records(
        make_cycle_records([{"seq": 1, "t": 0.5, "xd": 0.06, "y": 0.058, "u": -3.0}])
    )
    text = text_of(state)
    assert "60.000 mm" in text and "-3.00 V" in text and "—" in text


def test_sparkline_and_voltage_bar():
    assert sparkline(np.arange(8.0), 8) == "▁▂▃▄▅▆▇█"
    assert sparkline(np.ones(50), 10) == "▁" * 10
    assert sparkline(np.array([np.nan]), 5) == ""
    assert len(sparkline(np.sin(np.linspace(0, 6, 5000)), 60)) == 60
    full = voltage_bar(24.0, width=21).plain
    assert full == "-24 ──────────│██████████ +24"
    assert voltage_bar(-12.0, width=21).plain == "-24 ─────█████│────────── +24"
    assert voltage_bar(0.0, width=21).plain.count("█") == 0


# --- the live loop -----------------------------------------------------------------------------
@pytest.fixture
def run():
    ring = Ring.create(CYCLE_DTYPE, 4096)
    control = RunControl.create()
    control.write_meta(META)
    yield ring, control
    for seg in (ring, control):
        seg.close()
        seg.unlink()


def publish(ring: Ring, recs: np.ndarray) -> None:
    for rec in recs.tolist():
        ring.publish(*rec)


def test_live_dashboard_renders_until_done(run):
    ring, control = run
    publish(ring, records(1500))
    control.state = RunState.DONE
    out = io.StringIO()
    console = Console(file=out, width=120, force_terminal=False)
    state = run_dashboard(ring.name, control.name, refresh_hz=50, console=console, key_fd=None)
    assert state.records_seen == 1500 and state.lost == 0 and state.run_state == "DONE"
    assert control.dashboard_heartbeat >= 1
    assert "60.000 mm" in out.getvalue() and "DONE" in out.getvalue()


def test_stop_key_on_a_terminal_requests_the_safe_stop(run):
    ring, control = run
    publish(ring, records(100))
    control.state = RunState.RUNNING
    master, slave = os.openpty()
    console = Console(file=io.StringIO(), width=120)
    thread = threading.Thread(
        target=run_dashboard,
        args=(ring.name, control.name),
        kwargs={"refresh_hz": 20, "console": console, "key_fd": slave},
    )
    thread.start()
    try:
        while control.dashboard_heartbeat == 0:
            time.sleep(0.01)
        assert not control.stop_requested
        os.write(master, b"x")  # not a stop key
        os.write(master, b"s")
        for _ in range(6000):
            if control.stop_requested:
                break
            time.sleep(0.005)
        assert control.stop_source == StopSource.DASHBOARD_KEY
    finally:
        control.state = RunState.DONE
        thread.join(30)
        os.close(master)
        os.close(slave)
    assert not thread.is_alive()
