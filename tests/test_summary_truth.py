"""The summary tells the truth (issue 14, deliverable 8): the conditioner's state after the stop,
the last COMMAND actually sent, and timing percentiles at the resolution of the measurement.

Each figure of summary.json is checked against an independent record of the same thing: the
raw CAN log (frames.log, decoded with cantools) and the recorded cycles (cycles.npy).
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from rig.cli import main
from rig.protocol import default_dbc_path
from test_faults_support import execute, fault, realtime_rig_toml

# More [limits] for this test's profile.
TRUTH_LIMITS = """saturation_max_s = 100.0
position_min_m = -0.124
position_max_m = 0.124"""


def decoded(log: Path) -> list[tuple[str, bool, dict]]:
    """(message name, received by the host, values) for every frame of the raw log."""
    db = cantools.database.load_file(str(default_dbc_path()))
    with can.LogReader(str(log)) as reader:
        return [(db.get_message_by_frame_id(m.arbitration_id).name, m.is_rx,
                 db.decode_message(m.arbitration_id, m.data)) for m in reader]


def run(tmp_path: Path, channel: str, *argv: str, stopped_ok: bool = False) -> dict:
    rig = tmp_path / "rig.toml"
    rig.write_text(realtime_rig_toml("truth", channel, TRUTH_LIMITS))
    out = tmp_path / "run"
    code = main(["run", "--rig", str(rig), "--no-dashboard", "--quiet", "--out", str(out),
                 *argv])
    assert code in ((0, 1) if stopped_ok else (0,))
    return json.loads((out / "summary.json").read_text())


def test_state_after_the_stop_and_last_command_are_what_the_bus_carried(tmp_path, channel):
    summary = run(tmp_path, channel, "--lockstep", "--duration", "0.5")
    frames = decoded(Path(summary["run_dir"]) / "frames.log")
    commands = [v for name, rx, v in frames if name == "COMMAND" and not rx]
    assert any(c["Enable"] == 1 for c in commands)  # the run was enabled...
    last = commands[-1]
    assert summary["last_command"] == {"voltage_V": last["ValveVoltage"],
                                       "enable": bool(last["Enable"]),
                                       "fault_clear": bool(last["FaultClear"]),
                                       "counter": last["Counter"]}
    assert summary["last_command"]["enable"] is False
    # ...and what the conditioner said last, after the safe stop's disabling COMMANDs.
    reports = [(name, v) for name, rx, v in frames if rx and name in ("FEEDBACK", "STATUS")]
    name, values = reports[-1]
    cond = summary["conditioner"]
    assert cond["state_from"] == f"{name} after the safe stop"
    if name == "FEEDBACK":
        assert values["Enabled"] == 0 and cond["enabled_after_stop"] is False
    assert cond["state"] == "DISABLED"


def test_a_latched_fault_is_the_state_after_the_stop(tmp_path, channel):
    summary, _ = execute(tmp_path, channel, [fault("sensor_out_of_range", duration_s=1.0)],
                         record=True)
    assert summary["exit"].startswith("stopped: conditioner fault SENSOR_RANGE latched")
    assert summary["conditioner"]["state"] == "FAULT"
    assert summary["conditioner"]["state_from"].endswith("after the safe stop")
    assert summary["last_command"]["enable"] is False
    assert summary["last_command"]["voltage_V"] == 0.0


def _nearest_rank(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q, method="inverted_cdf"))


@pytest.mark.parametrize(("field", "key"), [("lateness", "lateness_us"),
                                            ("compute", "compute_us")])
def test_timing_percentiles_match_the_recorded_cycles(tmp_path, channel, field, key):
    # Real time (in lockstep lateness is 0 by definition): whatever the machine's noise, the
    # summary's percentiles are those of the recorded per-cycle values, to a bin's width
    # (a loaded machine may stop the run early: the figures must be true all the same).
    summary = run(tmp_path, channel, "--duration", "1.0", stopped_ok=True)
    cycles = np.load(Path(summary["run_dir"]) / "cycles.npy")
    assert len(cycles) == summary["cycles"]
    values = cycles[field]
    for q, name in ((50, "p50"), (99, "p99")):
        want_us = _nearest_rank(values, q) * 1e6
        width_us = 0.001 if want_us < 100.0 else 1.0  # 1 ns bins below 100 µs, then 1 µs
        got_us = summary["timing"][key][name]
        assert abs(got_us - want_us) <= width_us + 0.0015, (name, got_us, want_us)
    assert summary["timing"][key]["max"] == pytest.approx(values.max() * 1e6, abs=0.001)
