"""Small statistics helpers shared by the bench parts (numpy: this is offline analysis)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def median(values: Sequence[float]) -> float:
    return float(np.median(np.asarray(values, dtype=float))) if len(values) else math.nan


def percentiles_us(ns: np.ndarray) -> dict[str, float]:
    """Median and p99 (and p99.9, max) of nanosecond samples, in microseconds."""
    if ns.size == 0:
        return {"median": math.nan, "p99": math.nan, "p999": math.nan, "max": math.nan}
    us = ns.astype(float) / 1e3
    p50, p99, p999 = np.percentile(us, (50.0, 99.0, 99.9))
    return {"median": round(float(p50), 3), "p99": round(float(p99), 3),
            "p999": round(float(p999), 3), "max": round(float(us.max()), 3)}


def ratio(a: float, b: float) -> float | None:
    """a / b, or None when b is zero (a ratio to nothing is not a number to compare)."""
    if b == 0 or not (math.isfinite(a) and math.isfinite(b)):
        return None
    return a / b


def vm_status() -> dict[str, int]:
    """VmRSS, RssAnon, RssShmem of this process in bytes, from /proc/self/status."""
    out = {}
    with open("/proc/self/status") as status:
        for line in status:
            key, _, rest = line.partition(":")
            if key in ("VmRSS", "RssAnon", "RssShmem"):
                out[key] = int(rest.split()[0]) * 1024
    return out


def budget(name: str, value: float | None, limit: float, op: str, unit: str = "") -> dict:
    """One budget line: value `op` limit, with `op` one of '<=', '>=', '<'."""
    if value is None or not math.isfinite(value):
        ok = False
    elif op == "<=":
        ok = value <= limit
    elif op == ">=":
        ok = value >= limit
    elif op == "<":
        ok = value < limit
    else:
        raise ValueError(f"unknown comparison {op!r}")
    return {"name": name, "value": value, "limit": limit, "op": op, "unit": unit, "ok": ok}
