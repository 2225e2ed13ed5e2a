"""tools/soak --quick: the soak's short version in CI, and the tally it prints and writes.

About 60 s of lockstep rig time on the embedded rig: a clean segment, one segment for each
fault that must stop the run (e-stop, supply loss, long feedback loss) after the absorbable
ones, and segments of absorbable faults only; every cycle run must be recorded.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SOAK = Path(__file__).resolve().parent.parent / "tools" / "soak"


def test_quick_soak_reacts_correctly_to_every_injected_fault(tmp_path):
    done = subprocess.run([sys.executable, str(SOAK), "--quick", "--seed", "3",
                           "--out", str(tmp_path)], capture_output=True, text=True,
                          timeout=600, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    tally = json.loads((tmp_path / "tally.json").read_text())
    assert tally["wrong_reactions"] == []
    assert tally["rig_time_s"] >= 60.0
    assert tally["faults_injected"] == tally["reactions_correct"] > 10
    by_kind = tally["by_kind"]
    for kind in ("estop", "supply_loss", "feedback_loss"):
        assert by_kind[kind] == {"injected": 1, "correct": 1}, kind
    assert tally["stopped"] == 3 and tally["completed"] == tally["segments"] - 3
    assert tally["cycles_recorded"] == tally["cycles_run"] > 50_000
    assert tally["frames_lost"] == 0
    assert "reactions correct" in done.stdout and "wrong reactions    0" in done.stdout
    # Segments that reacted as expected leave nothing behind but the tally.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tally.json"]


def test_soak_refuses_bad_arguments(tmp_path):
    done = subprocess.run([sys.executable, str(SOAK), "--hours", "-1", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 2
    assert "--hours must be > 0" in done.stderr
