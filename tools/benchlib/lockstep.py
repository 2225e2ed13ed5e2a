"""Lockstep speed: the full stack (host cycle + emulator in one thread) and the emulator alone.

The full stack is `Cycle.run` on the stack `rig run --lockstep` builds (benchlib.stack); the
emulator alone is tools/bench_emulator.py's `bench_emulator` (serve_pending after SYNC and after
COMMAND on a virtual bus, with a minimal host). Rounds alternate the two.
"""

from __future__ import annotations

import gc
from typing import Any

from bench_emulator import bench_emulator
from benchlib.stack import build
from benchlib.stats import budget, median

PERIOD_US = 1000.0
BUDGET_FULL_X = 10.0
BUDGET_EMULATOR_X = 20.0


def full_stack_us(seconds: float) -> float:
    """µs of wall time per enabled lockstep cycle of the whole stack."""
    stack = build(seconds)
    try:
        gc.collect()
        result, wall = stack.run_cycles()
    finally:
        stack.close()
    if result.stop is not None or result.cycles == 0:
        raise RuntimeError(f"bench lockstep: the run stopped: {result.stop}")
    return wall / result.cycles * 1e6


def run(seconds: float, rounds: int) -> dict[str, Any]:
    cycles = round(seconds / 1e-3)
    full, emu, emu_loop = [], [], []
    for r in range(rounds):
        steps = ("full", "emulator") if r % 2 == 0 else ("emulator", "full")
        for step in steps:
            if step == "full":
                full.append(full_stack_us(seconds))
            else:
                inside, loop = bench_emulator("bench", cycles, f"rig-bench-emulator-{r}")
                emu.append(inside)
                emu_loop.append(loop)
    full_us, emu_us = median(full), median(emu)
    return {
        "seconds": seconds,
        "rounds": rounds,
        "full_stack_us_per_cycle": round(full_us, 2),
        "full_stack_x_real_time": round(PERIOD_US / full_us, 2),
        "emulator_us_per_cycle": round(emu_us, 2),
        "emulator_x_real_time": round(PERIOD_US / emu_us, 2),
        "emulator_loop_minimal_host_us": round(median(emu_loop), 2),
        "host_share_us": round(full_us - emu_us, 2),
        "budgets": [
            budget("full stack × real time", PERIOD_US / full_us, BUDGET_FULL_X, ">=", "×"),
            budget("emulator × real time", PERIOD_US / emu_us, BUDGET_EMULATOR_X, ">=", "×"),
        ],
    }
