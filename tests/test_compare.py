"""`rig compare`: the quick study end to end through `main`, and its parts on known inputs.

The quick study runs the real stack (host cycle + emulator, lockstep) for every reference with
short durations; the assertions are on the numbers it computes and on the files it writes.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from rig.compare import main
from rig.compare.analysis import control_effort, disturbance_estimate
from rig.compare.findings import ranking_findings
from rig.compare.paper import NOT_TABULATED, load_paper_results, paper_value
from rig.compare.study import (
    DISTURBANCE,
    PRIMARY,
    REFERENCES,
    build_tasks,
    table_name,
)
from rig.compare.tables import PAPER_CELLS
from rig.errors import ConfigError
from rig.plant import load_plant
from rig.record import CYCLE_DTYPE

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
SECTION_TITLES = ("Table 2", "Table 3", "Table 4", "Table 5", "Fig. 16", "Fig. 8", "Fig. 7",
                  "Are the gain sets usable", "Study timing", "Findings")


def _strict(text: str) -> object:
    def refuse(name: str) -> None:
        raise ValueError(f"non-JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("compare")
    assert main(out_dir=out, quick=True, jobs=2) == 0
    return out


def test_quick_study_writes_every_run_and_table(quick: Path) -> None:
    doc = _strict((quick / "compare.json").read_text())
    names = {t.name for t in build_tasks(quick=True)}
    assert set(doc["runs"]) == names
    for name, run in doc["runs"].items():
        s = run["summary"]
        assert s["exit"] == "completed", (name, s["exit"])
        for key in ("M_e_mm", "mu_e_mm", "sigma_e_mm"):
            assert math.isfinite(s["metrics"][key]), (name, key)
        assert s["cycles"] > 0 and (quick / "runs" / name / "summary.json").is_file()
    step = doc["runs"][table_name("step", PRIMARY, "absmc")]["summary"]["metrics"]["step"]
    assert step["overshoot_pct"] >= 0.0 and step["steady_state_error_mm"] >= 0.0
    accel = doc["runs"][table_name("stochastic", PRIMARY, "smc")]["summary"]["metrics"]
    assert accel["acceleration"]["sigma_e_m_s2"] > 0.0
    assert doc["findings"]

    md = (quick / "compare.md").read_text()
    for title in SECTION_TITLES:
        assert f"## {title}" in md, title
    rows = [line for line in md.splitlines() if line.startswith("| ")]
    assert len(rows) > 30
    for line in rows:
        cells = [c.strip() for c in line.strip("|").split(" | ")]
        assert all(cells), line  # every field filled
        assert "n/a" not in cells, line
    # The paper's published values sit beside ours, as printed.
    assert re.search(r"\| bench plant, bench gains \| ABSMC \| [0-9.]+ \| 0\.3752 \|", md)


def test_quick_study_absmc_and_smc_ahead_of_pid_on_the_sine(quick: Path) -> None:
    runs = _strict((quick / "compare.json").read_text())["runs"]
    m = {c: runs[table_name("sine", PRIMARY, c)]["summary"]["metrics"]
         for c in ("pid", "smc", "absmc")}
    for key in ("M_e_mm", "mu_e_mm", "sigma_e_mm"):
        assert m["absmc"][key] < m["pid"][key], key
        assert m["smc"][key] < m["pid"][key], key


def test_quick_disturbance_estimate_follows_the_uncertainty(quick: Path) -> None:
    runs = _strict((quick / "compare.json").read_text())["runs"]
    run = runs[f"disturbance-{PRIMARY.key}-absmc"]
    assert run["disturbance"]["amplitude_N"] == DISTURBANCE["amplitude_N"]
    d = run["analysis"]["disturbance"]
    # The emulator applied the load (read back from the load cell) and F̂ moved with F.
    assert d["load_force_peak_N"] > 0.5 * DISTURBANCE["amplitude_N"]
    assert d["vs_lumped"]["correlation"] > 0.5


def test_paper_results_cover_every_cell_the_tables_use() -> None:
    paper = load_paper_results()
    for path in PAPER_CELLS:
        assert isinstance(paper_value(paper, path), float), path
    assert paper_value(paper, None) == NOT_TABULATED
    assert paper_value(paper, ("table2", "absmc", "M_e")) == 0.3752
    assert paper_value(paper, ("table5", "pid", "overshoot")) == 36.44
    for key in ("fig7", "fig8", "fig16"):
        assert paper[key]["tabulated"] is False
    with pytest.raises(ConfigError, match="table9"):
        paper_value(paper, ("table9", "absmc", "M_e"))


def test_study_references_are_the_experiment_files() -> None:
    for key, spec in REFERENCES.items():
        with open(ROOT / "hil" / "experiments" / f"{key}.toml", "rb") as fh:
            assert tomllib.load(fh)["trajectory"] == spec.trajectory, key
    with open(ROOT / "hil" / "experiments" / "sine-disturbance.toml", "rb") as fh:
        table = tomllib.load(fh)["disturbance"]
    assert {k: table[k] for k in DISTURBANCE} == DISTURBANCE


def test_control_effort_tells_a_limit_cycle_from_noise() -> None:
    t = np.arange(0.0, 3.0, 1e-3)
    rng = np.random.default_rng(0)
    cycles = np.zeros(t.size, dtype=CYCLE_DTYPE)
    cycles["t"] = t
    cycles["u"] = 2.0 * np.sin(2 * np.pi * t) + 0.05 * rng.standard_normal(t.size)
    calm = control_effort(cycles, 0.5, 1e-3)
    assert not calm["limit_cycle"] and calm["u_hf_rms_V"] < 0.1
    cycles["u"] += 5.0 * np.sin(2 * np.pi * 117.0 * t)
    ringing = control_effort(cycles, 0.5, 1e-3)
    assert ringing["limit_cycle"]
    assert abs(ringing["u_hf_peak_hz"] - 117.0) < 1.0
    assert abs(ringing["u_hf_rms_V"] - 5.0 / math.sqrt(2)) < 0.1


def test_disturbance_estimate_recovers_the_load_term_from_a_10ms_load_cell() -> None:
    plant = load_plant("bench")
    t = np.arange(0.0, 3.0, 1e-3)
    f_true = 400.0 * np.sin(2 * np.pi * t)
    cycles = np.zeros(t.size, dtype=CYCLE_DTYPE)
    cycles["t"] = t
    cycles["f_load"] = f_true[(np.arange(t.size) // 10) * 10]  # AUX: a new value every 10 ms
    cycles["F_hat"] = -400.0 * 2 * np.pi * np.cos(2 * np.pi * t) / plant.m  # exactly −ḟ/m
    d = disturbance_estimate(cycles, 0.5, 1e-3, plant, load_plant("paper"), 0.05)
    assert d["vs_load"]["correlation"] > 0.99
    assert abs(d["vs_load"]["gain"] - 1.0) < 0.05
    cycles["F_hat"] *= -1.0  # the printed adaptation sign: estimate against the truth
    assert disturbance_estimate(cycles, 0.5, 1e-3, plant, load_plant("paper"),
                                0.05)["vs_load"]["correlation"] < -0.99


def _fake(me: float) -> dict:
    return {"summary": {"exit": "completed", "metrics": {"M_e_mm": me}}}


def test_findings_follow_the_numbers() -> None:
    names = {c: table_name("sine", PRIMARY, c) for c in ("pid", "smc", "absmc")}
    paper_like = {names["absmc"]: _fake(0.1), names["smc"]: _fake(0.5), names["pid"]: _fake(2)}
    text = ranking_findings(paper_like)[0]
    assert "is reproduced" in text and "ABSMC 0.1000 mm < SMC 0.5000 mm" in text
    reversed_ = {names["absmc"]: _fake(3.0), names["smc"]: _fake(0.5), names["pid"]: _fake(2)}
    assert "not reproduced (SMC < PID < ABSMC)" in ranking_findings(reversed_)[0]


def test_the_stopped_footnote_only_under_tables_with_a_stopped_run():
    from rig.compare.tables import STOPPED_NOTE, Section, note_stops

    clean = Section("k", "t", ["M_e"], rows=[["0.215"], ["0.301"]])
    note_stops(clean)
    assert STOPPED_NOTE not in clean.notes
    stopped = Section("k", "t", ["M_e"], rows=[["0.215"], ["4.1 †"]])
    note_stops(stopped)
    assert stopped.notes == [STOPPED_NOTE]


def test_quick_study_reports_margins_for_every_gain_set(quick: Path, monkeypatch) -> None:
    import rig.compare.margins as cm

    doc = _strict((quick / "compare.json").read_text())
    margins = doc["margins"][PRIMARY.key]
    for controller in ("pid", "smc", "absmc"):
        measured, linear = margins[controller]["measured"], margins[controller]["linear"]
        assert measured["gain_db"]["probes"] == 5 and measured["delay_ms"]["probes"] == 5
        assert 0.0 < measured["gain_db"]["value"] < 30.0 and linear["closed_loop_stable"]
    md = (quick / "compare.md").read_text()
    assert re.search(r"\| bench plant, bench gains \| ABSMC \|.* dB / [0-9.]+ dB \|", md)

    def no_probe(_args):
        raise AssertionError("a cached margin was measured again")

    monkeypatch.setattr(cm, "_one", no_probe)
    assert cm.compare_margins((PRIMARY,), quick, jobs=1) == doc["margins"]
