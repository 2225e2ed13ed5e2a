"""tools/bench runs every part end to end with tiny durations and reports every figure.

The budgets themselves are not asserted (timing on a shared machine is the benchmark's
business, not a test's); what is asserted is that each figure exists, is a number where it
must be one, is consistent with the figures it is derived from, and that the exit status
follows the budget verdicts.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parents[1] / "tools" / "bench"
EXIT_OK, EXIT_OVER_BUDGET = 0, 3
STAGES = ("bus recv", "decode", "estimate", "reference", "control+saturate", "interlocks",
          "encode", "bus send", "frame tap", "publish record", "monitor", "loop (other)")


def _bench(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHON=sys.executable)
    return subprocess.run([str(TOOL), *args], capture_output=True, text=True, timeout=timeout,
                          check=False, env=env)


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def _check_budgets(part: dict) -> None:
    for b in part["budgets"]:
        assert set(b) == {"name", "value", "limit", "op", "unit", "ok"}
        if b["ok"]:
            assert _finite(b["value"])
            v, lim = b["value"], b["limit"]
            assert {"<=": v <= lim, ">=": v >= lim, "<": v < lim}[b["op"]]
    assert part["ok"] == all(b["ok"] for b in part["budgets"])


@pytest.fixture(scope="module")
def quick(tmp_path_factory) -> tuple[subprocess.CompletedProcess, dict]:
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    result = _bench("--quick", "--json", str(out))
    assert result.returncode in (EXIT_OK, EXIT_OVER_BUDGET), result.stderr
    return result, json.loads(out.read_text())


def test_every_part_runs_and_the_exit_status_follows_the_budgets(quick) -> None:
    result, doc = quick
    assert list(doc["parts"]) == ["codec", "cycle", "realtime", "helpers", "lockstep", "growth",
                                  "compare"]
    assert doc["quick"] is True and doc["command"].startswith("tools/bench --quick")
    for part in doc["parts"].values():
        _check_budgets(part)
    assert doc["ok"] == all(p["ok"] for p in doc["parts"].values())
    assert (result.returncode == EXIT_OK) == doc["ok"]
    assert "budgets" in result.stdout and "host total" in result.stdout


def test_codec_ratios_are_cantools_over_fast(quick) -> None:
    codec = quick[1]["parts"]["codec"]
    assert (codec["rounds"], codec["number"]) == (3, 20)
    assert {(r["frame"], r["op"]) for r in codec["results"]} >= {("COMMAND", "encode"),
                                                                  ("FEEDBACK", "decode")}
    for r in codec["results"]:
        assert math.isclose(r["ratio"], r["cantools_us"] / r["fast_us"])
    assert [b["name"] for b in codec["budgets"]] == ["COMMAND encode cantools/fast",
                                                     "FEEDBACK decode cantools/fast"]


def test_cycle_breakdown_has_every_stage_and_counts_the_bus(quick) -> None:
    cycle = quick[1]["parts"]["cycle"]
    assert cycle["cycles_per_run"] == 500
    assert list(cycle["stages_us"]) == list(STAGES)
    for figures in (*cycle["stages_us"].values(), cycle["total_us"], cycle["emulator_us"],
                    cycle["breakdown_total_us"]):
        assert all(_finite(figures[k]) for k in ("median", "p99", "p999", "max"))
        assert figures["median"] <= figures["p99"] <= figures["max"]
    # Two host sends per cycle (SYNC and COMMAND), at least the FEEDBACK received.
    assert cycle["sends_per_cycle"] == 2.0
    assert cycle["recvs_per_cycle"] >= 1.0
    assert math.isclose(cycle["total_without_bus_send_median_us"],
                        cycle["total_us"]["median"] - cycle["stages_us"]["bus send"]["median"],
                        abs_tol=1e-2)
    assert [b["name"] for b in cycle["budgets"]] == ["host cycle median", "host cycle p99"]


def test_realtime_pairs_rig_run_with_a_rendered_dashboard_and_a_bare_loop(quick) -> None:
    rt = quick[1]["parts"]["realtime"]
    assert (rt["seconds"], rt["pairs"]) == (2.0, 1)
    (rig,), (bare,) = rt["rig_runs"], rt["bare_runs"]
    # Periods skipped after a miss (policy "skip") are not cycles: at most 2 s worth. A loaded
    # machine may stall the process past the emulator's 20 ms watchdog: the run then stops
    # safely, and its figures are still reported.
    assert rig["exit"] == "completed" or rig["exit"].startswith("stopped: ")
    assert 0 < rig["cycles"] <= 2000
    assert rig["dashboard_rendered"] and rig["dashboard_bytes"] > 1000
    assert rig["dashboard_exit"] == 0 and rig["recorder_exit"] == 0
    assert bare["stop"] is None and bare["cycles"] >= 1
    for run in (rig, bare):
        assert 0.0 <= run["miss_fraction"] <= 1.0
        assert all(_finite(run[k]) for k in ("lateness_p50_us", "lateness_p99_us",
                                             "lateness_p999_us"))
    for key in ("miss_fraction", "lateness_p50_us", "lateness_p99_us", "lateness_p999_us"):
        assert rt["rig"][key] == rig[key] and rt["bare"][key] == bare[key]
        if bare[key]:
            assert math.isclose(rt["ratios"][key], rig[key] / bare[key])
    assert rt["p99_delta_us"] == rig["lateness_p99_us"] - bare["lateness_p99_us"]


def test_helpers_pairs_the_same_run_with_dashboard_and_recorder_on_and_off(quick) -> None:
    h = quick[1]["parts"]["helpers"]
    (on,), (off,) = h["on_runs"], h["off_runs"]
    assert on["dashboard_rendered"] and on["recorder_exit"] == 0
    assert off["recorder_exit"] is None and off["dashboard_exit"] is None
    for key in ("miss_fraction", "lateness_p50_us", "lateness_p99_us", "lateness_p999_us"):
        assert h["on"][key] == on[key] and h["off"][key] == off[key]
    assert h["p99_delta_us"] == on["lateness_p99_us"] - off["lateness_p99_us"]
    assert [b["name"] for b in h["budgets"]] == ["miss fraction helpers on/off",
                                                 "lateness p99 on − off"]


def test_lockstep_speeds_are_multiples_of_real_time(quick) -> None:
    ls = quick[1]["parts"]["lockstep"]
    for us, x in (("full_stack_us_per_cycle", "full_stack_x_real_time"),
                  ("emulator_us_per_cycle", "emulator_x_real_time")):
        assert ls[us] > 0 and math.isclose(ls[x], 1000.0 / ls[us], rel_tol=1e-2)
    assert ls["emulator_loop_minimal_host_us"] > 0


def test_growth_reports_time_and_memory_of_each_run(quick) -> None:
    g = quick[1]["parts"]["growth"]
    assert [r["seconds"] for r in g["runs"]] == [0.3, 3.0, 0.3]
    for run in g["runs"]:
        assert run["cycles"] == round(run["seconds"] * 1000)
        assert run["rss_before"] > 0 and run["rss_after"] > 0
        assert run["rss_growth"] == run["rss_after"] - run["rss_before"]
        assert run["ring_bytes"] > 0
    assert math.isclose(g["per_cycle_ratio"], g["long_us_per_cycle"] / g["short_us_per_cycle"],
                        rel_tol=1e-2)


def test_compare_reports_wall_time_or_why_not(quick) -> None:
    c = quick[1]["parts"]["compare"]
    assert c["quick"] is True and c["budgets"] == []  # the 60 s budget is for the full study
    if c["available"]:
        assert c["wall_s"] > 0 and c["exit_code"] == 0
    else:
        assert c["reason"]


def test_one_part_only(tmp_path) -> None:
    out = tmp_path / "codec.json"
    result = _bench("--quick", "--part", "codec", "--json", str(out), timeout=120)
    assert result.returncode in (EXIT_OK, EXIT_OVER_BUDGET), result.stderr
    assert list(json.loads(out.read_text())["parts"]) == ["codec"]


def test_bad_arguments_exit_2() -> None:
    result = _bench("--pairs", "0", timeout=60)
    assert result.returncode == 2
    assert "--pairs at least 1" in result.stderr
    assert _bench("--part", "nothing", timeout=60).returncode == 2
