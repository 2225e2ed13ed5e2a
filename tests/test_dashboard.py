"""The dashboard: state from plain records, render to text, the live loop with keys on a pty."""

from __future__ import annotations

import io
import os
import re
import threading
import time

import numpy as np
import pytest
from rich.cells import cell_len
from rich.console import Console

from rig.dashboard import DashboardState, render, run_dashboard, sparkline, voltage_bar
from rig.dashboard.plot import Series, braille_plot, value_range
from rig.dashboard.render import bus_condition
from rig.record.layout import CYCLE_DTYPE, CondState, make_cycle_records
from rig.record.ring import Ring
from rig.record.runcontrol import RunControl, RunState, StopSource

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


def text_of(state: DashboardState, width: int = 120, height: int = 45) -> str:
    console = Console(record=True, width=width, height=height, file=io.StringIO())
    console.print(render(state))
    return console.export_text()


SIZES = ((80, 24), (120, 45), (200, 60))


def assert_fits(text: str, width: int, height: int) -> list[str]:
    """No line wider than the terminal (nothing wrapped) and no more lines than it has."""
    lines = text.rstrip("\n").split("\n")
    assert len(lines) <= height, f"{len(lines)} lines on a {width}x{height} terminal"
    widest = max(cell_len(line) for line in lines)
    assert widest <= width, f"a line of {widest} cells on a {width}x{height} terminal"
    assert "…" not in text, "a value was cut"
    return lines


@pytest.mark.parametrize(("width", "height"), SIZES)
def test_dashboard_fits_the_terminal_and_shows_everything(width, height):
    state = DashboardState.from_records(records(6000), run_state="RUNNING",
                                        meta={**META, "last_trip": None})
    text = text_of(state, width, height)
    lines = assert_fits(text, width, height)
    assert len(lines) >= height - 1, "the trace takes the height that is left"
    header = lines[0]
    for word in ("step-60mm", "ABSMC", "RUNNING", "ENABLED", "t 6.0/10.0 s"):
        assert word in header
    for label in ("reference", "position", "+0.500 mm", "+7.50 V", "62.00 bar", "late",
                  "feedback", "tx errors", "CRC/cnt", "cond", "misses"):
        assert label in text, label
    assert "s / q / Ctrl-C: safe stop" in lines[-1]
    braille = [ln for ln in lines if any("\u2800" <= ch <= "\u28ff" for ch in ln)]
    assert len(braille) >= 3, "the position and error traces are drawn"


@pytest.mark.parametrize(("width", "height"), SIZES)
def test_after_a_trip_the_final_frame_tells_the_truth(width, height):
    cause = "tracking error: |e| = 5.21 mm > 5.00 mm for 10 cycles at t = 3.204 s"
    meta = {**META, "last_trip": cause, "stop_reason": cause, "exit": f"stopped: {cause}"}
    state = DashboardState.from_records(records(3000, trips=1), run_state="DONE", meta=meta)
    text = text_of(state, width, height)
    lines = assert_fits(text, width, height)
    flat = " ".join(" ".join(lines).split())
    assert cause in flat, "the trip text is shown whole"
    assert "STOPPED" in lines[0] and "DONE" not in lines[0]
    assert "ENABLED" not in text, "the safe stop has disabled the conditioner"
    assert "0 V, off sent" in lines[0]
    assert "safe stop" not in lines[-1], "no key offered once the run is over"


def test_a_completed_run_says_completed():
    meta = {**META, "last_trip": None, "stop_reason": None, "exit": "completed"}
    state = DashboardState.from_records(records(), run_state="DONE", meta=meta)
    header = text_of(state, 80, 24).splitlines()[0]
    assert "COMPLETED" in header and "ENABLED" not in header


def test_controllers_without_an_estimate_show_no_f_hat():
    state = DashboardState.from_records(records(F_hat=0.0), run_state="RUNNING",
                                        meta={**META, "controller": "smc"})
    line = next(ln for ln in text_of(state).splitlines() if "F̂" in ln)
    assert "—" in line and "+0.0" not in line


def test_bus_state_and_transmit_errors():
    quiet = DashboardState.from_records(records(), run_state="RUNNING", meta=META)
    assert bus_condition(quiet) == ("ok", "green")
    refused = records(2000)
    refused["tx_errors"][1500:] = 3
    state = DashboardState.from_records(refused, run_state="RUNNING", meta=META)
    assert bus_condition(state)[0] == "send refused"
    assert re.search(r"tx errors\s+3\s", text_of(state))
    errors = records(2000)
    errors["error_frames"][1800:] = 9
    assert bus_condition(DashboardState.from_records(errors))[0] == "error frames"
    silent = records(2000, rx_frames=5)
    assert bus_condition(DashboardState.from_records(silent))[0] == "silent"


def test_braille_plot_draws_a_line_in_its_box():
    t = np.linspace(0.0, 1.0, 1000)
    ramp = Series(t, t, "cyan")
    rows = braille_plot([ramp], width=10, height=2, t_span=(0.0, 1.0), y_range=(0.0, 1.0))
    assert len(rows) == 2 and all(row.cell_len == 10 for row in rows)
    # a rising line: bottom-left and top-right cells are inked, top-left and bottom-right not
    assert rows[1].plain[0] != " " and rows[0].plain[-1] != " "
    assert rows[0].plain[0] == " " and rows[1].plain[-1] == " "
    flat = Series(t, np.zeros_like(t), "red")
    assert value_range([flat])[0] < 0.0 < value_range([flat])[1]
    empty = braille_plot([Series(t, np.full_like(t, np.nan), "red")], 5, 1, (0, 1), (0, 1))
    assert empty[0].plain == " " * 5


def test_render_shows_the_known_values():
    state = DashboardState.from_records(records(), run_state="RUNNING", meta=META)
    text = text_of(state)
    assert "60.000 mm" in text and "59.500 mm" in text and "+0.500 mm" in text
    assert "+7.50 V" in text
    assert "62.00 bar" in text and "31.00 bar" in text
    assert "+123.4 m/s³" in text
    lateness = next(line for line in text.splitlines() if "late " in line)
    assert re.search(r"late\s+50\s+98\s+99", lateness)
    assert "180" in next(line for line in text.splitlines() if "feedback" in line)
    assert "misses  7 streak 3" in text and "policy skip" in text
    assert "RUNNING" in text and "ENABLED" in text and "step-60mm" in text and "ABSMC" in text
    assert "t 2.0/10.0 s" in text
    assert "virtual rig0 1 Mbit/s" in text
    assert "watchdog expired" in text
    assert "WARNING" not in text


def test_render_shows_fault_and_the_counter_rates():
    state = DashboardState.from_records(
        records(cond_state=int(CondState.FAULT), cond_fault=6, trips=1), run_state="STOPPING"
    )
    text = text_of(state)
    assert "FAULT" in text and "SENSOR_RANGE" in text and "STOPPING" in text
    # tx counter rises 2 per 1 ms cycle, rx 3: 2000 and 3000 frames per second
    assert re.search(r"tx/rx /s\s+2000/3000\s", text)
    assert re.search(r"CRC/cnt\s+4/5\s", text) and re.search(r"err frames\s+6\s", text)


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
    assert re.search(r"M_e\s+3.000 mm", text) and re.search(r"μ_e\s+2.500 mm", text)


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
