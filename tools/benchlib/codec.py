"""Codec: the compiled per-cycle codec against cantools (tools/bench_codec.py's own run)."""

from __future__ import annotations

from typing import Any

from bench_codec import BUDGET_RATIO
from bench_codec import run as run_codec
from benchlib.stats import budget

BUDGETED = (("COMMAND", "encode"), ("FEEDBACK", "decode"))


def run(rounds: int, number: int) -> dict[str, Any]:
    report = run_codec(rounds, number)
    by_key = {(r["frame"], r["op"]): r for r in report["results"]}
    return {
        "rounds": rounds,
        "number": number,
        "cantools": report["cantools"],
        "results": report["results"],
        "budgets": [budget(f"{frame} {op} cantools/fast", by_key[(frame, op)]["ratio"],
                           BUDGET_RATIO, ">=", "×") for frame, op in BUDGETED],
    }
