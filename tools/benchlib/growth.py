"""Growth: per-cycle cost and memory of a short and a ten times longer lockstep run.

Runs short, long, short; the long run's per-cycle time is compared with the median of the
short ones. Memory is read from /proc/self/status after the stack is built (the Trace and the
rings are allocated then, every page of the rings written once) and after the cycles: neither
anonymous nor shared memory may grow with the run.
"""

from __future__ import annotations

import gc
from typing import Any

from benchlib.stack import build
from benchlib.stats import budget, median, vm_status

BUDGET_RATIO = 1.1
ANON_SLACK_BYTES = 1 << 20  # allocator noise: a few free lists, an interned string or two


def _one(seconds: float) -> dict[str, Any]:
    stack = build(seconds)
    try:
        gc.collect()
        before = vm_status()
        result, wall = stack.run_cycles()
        gc.collect()
        after = vm_status()
        rings = (stack.cycles_ring.capacity * stack.cycles_ring.record_size
                 + stack.frames_ring.capacity * stack.frames_ring.record_size)
    finally:
        stack.close()
    if result.stop is not None:
        raise RuntimeError(f"bench growth: the run stopped: {result.stop}")
    return {
        "seconds": seconds,
        "cycles": result.cycles,
        "us_per_cycle": round(wall / result.cycles * 1e6, 3),
        "rss_before": before["VmRSS"],
        "rss_after": after["VmRSS"],
        "rss_growth": after["VmRSS"] - before["VmRSS"],
        "anon_growth": after["RssAnon"] - before["RssAnon"],
        "shmem_growth": after["RssShmem"] - before["RssShmem"],
        "ring_bytes": rings,
    }


def run(short_s: float, long_s: float) -> dict[str, Any]:
    first = _one(short_s)
    long = _one(long_s)
    second = _one(short_s)
    short_us = median([first["us_per_cycle"], second["us_per_cycle"]])
    ratio = long["us_per_cycle"] / short_us
    anon_excess = long["anon_growth"]
    return {
        "short_s": short_s,
        "long_s": long_s,
        "runs": [first, long, second],
        "short_us_per_cycle": round(short_us, 3),
        "long_us_per_cycle": long["us_per_cycle"],
        "per_cycle_ratio": round(ratio, 3),
        "budgets": [
            budget("per-cycle time long/short", ratio, BUDGET_RATIO, "<=", "×"),
            budget("anonymous memory growth (long run)", anon_excess / 2**20,
                   ANON_SLACK_BYTES / 2**20, "<=", "MiB"),
            budget("shared memory growth (long run)", long["shmem_growth"] / 2**20, 0.0,
                   "<=", "MiB"),
        ],
    }
