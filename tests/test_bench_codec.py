"""tools/bench_codec.py runs end to end and reports every figure (its budget is not checked here:
timing on a shared machine is the benchmark's business, not a test's)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "tools" / "bench_codec.py"
EXIT_OK, EXIT_OVER_BUDGET = 0, 3


def test_quick_run_reports_every_frame_and_op(tmp_path) -> None:
    out = tmp_path / "bench.json"
    result = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--json", str(out)],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert result.returncode in (EXIT_OK, EXIT_OVER_BUDGET), result.stderr
    report = json.loads(out.read_text())
    assert (report["rounds"], report["number"]) == (3, 20)
    assert report["budget_ratio"] == 5.0
    pairs = {(r["frame"], r["op"]) for r in report["results"]}
    frames = ("SYNC", "COMMAND", "FEEDBACK")
    assert pairs == {(f, op) for f in frames for op in ("encode", "decode")}
    for r in report["results"]:
        for key in ("fast_us", "cantools_us", "ratio"):
            assert math.isfinite(r[key]) and r[key] > 0, (r["frame"], r["op"], key)
        assert math.isclose(r["ratio"], r["cantools_us"] / r["fast_us"])
    assert report["ok"] == all(r["ratio"] >= 5.0 for r in report["results"])
    assert (result.returncode == EXIT_OK) == report["ok"]
    for frame in frames:
        assert frame in result.stdout
    assert "cantools/fast" in result.stdout


def test_bad_arguments_exit_non_zero() -> None:
    result = subprocess.run(
        [sys.executable, str(SCRIPT), "--rounds", "0"],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert result.returncode == 2
    assert "--rounds and --number must be at least 1" in result.stderr
