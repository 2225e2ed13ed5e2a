"""Per-cycle host work of the lockstep stack, stage by stage, without touching the production loop.

The production `Cycle.run` runs unchanged; the benchmark hands it timed stand-ins for the
objects it calls: the pacing's wait marking the start of each cycle and a Scheduler subclass
its end, timing subclasses of the controller, estimator, interlocks, reference and bus classes,
and timed wrappers around the driver's codec functions, the frame tap, the record publish and
the emulator pump.
Each stand-in adds a Python call and two perf_counter_ns reads, so two kinds of run alternate:

- "breakdown": everything wrapped, for the split into stages (slightly inflated, see
  instrumentation_us in the report);
- "total": only the cycle's start/end and the emulator pump timed, for the budget figure.

The host's work is the cycle minus the emulator (in lockstep the emulator is served inside the
driver's sends; on a bench it is another machine).
"""

from __future__ import annotations

import gc
import time
from array import array
from typing import Any

import numpy as np

from benchlib.stack import Stack, build
from benchlib.stats import budget, median, percentiles_us
from rig.host.scheduler import Scheduler

STAGES = (
    "bus recv",  # drain RX: python-can virtual bus recv
    "decode",  # FEEDBACK and slow frames (fast codec, CRC, counters)
    "estimate",  # calibration + observer update/predict
    "reference",  # the ramped reference's sample
    "control+saturate",  # controller step (saturation is its last stage)
    "interlocks",
    "encode",  # COMMAND (the SYNC payloads are encoded once, before the run)
    "bus send",  # SYNC and COMMAND: python-can virtual bus send (deep copy per frame)
    "frame tap",  # raw-log publish of every frame sent and received
    "publish record",  # the cycle record to the shared-memory ring
    "monitor",  # the scheduler's finish: histograms, miss bookkeeping
)
EMULATOR = len(STAGES)
SENDS, RECVS = EMULATOR + 1, EMULATOR + 2
SLOTS = EMULATOR + 3
BUDGET_MEDIAN_US = 25.0
BUDGET_P99_US = 60.0
_pc = time.perf_counter_ns


class _Meter:
    """Per-stage nanoseconds of the cycle in progress, and one row per finished cycle."""

    def __init__(self, capacity: int) -> None:
        self.acc = [0] * SLOTS  # zeroed in place, never rebound: the wrappers hold it
        self.start = 0
        self.rows = [array("q", bytes(8 * capacity)) for _ in range(SLOTS + 1)]  # + total
        self.n = 0
        self.capacity = capacity

    def reset(self) -> None:
        self.acc[:] = [0] * SLOTS
        self.n = 0

    def close_cycle(self, end: int) -> None:
        acc = self.acc
        i = self.n
        if i < self.capacity:
            rows = self.rows
            for j in range(SLOTS):
                rows[j][i] = acc[j]
                acc[j] = 0
            rows[SLOTS][i] = end - self.start - rows[EMULATOR][i]
            self.n = i + 1


def _timed(fn, meter: _Meter, slot: int, count: int = -1):
    """fn, adding its duration to the stage `slot` (and 1 to the counter `count`)."""
    acc = meter.acc

    def wrapper(*args):
        t = _pc()
        try:
            return fn(*args)
        finally:
            acc[slot] += _pc() - t
            if count >= 0:
                acc[count] += 1

    return wrapper


def _retime(obj: Any, methods: dict[str, tuple[int, int]], meter: _Meter) -> None:
    """Give `obj` a subclass of its class whose listed methods are timed (slot, counter).

    A subclass rather than a proxy: attribute reads the cycle makes (est.x1, ctl.sigma, ...)
    stay ordinary reads, so the breakdown run does not pay a __getattr__ on each of them.
    """
    cls = type(obj)
    namespace: dict[str, Any] = {"__slots__": ()} if "__slots__" in cls.__dict__ else {}
    for name, (slot, count) in methods.items():
        namespace[name] = _timed_method(getattr(cls, name), meter, slot, count)
    obj.__class__ = type(cls)(f"Timed{cls.__name__}", (cls,), namespace)


def _timed_method(base, meter: _Meter, slot: int, count: int):
    timed = _timed(base, meter, slot, count)

    def method(self, *args):
        return timed(self, *args)

    return method


def _timing_scheduler(meter: _Meter) -> type[Scheduler]:
    monitor = STAGES.index("monitor")
    acc = meter.acc

    class TimedScheduler(Scheduler):
        """Marks the end of a cycle (after the monitor); `_mark_start` marks its start."""

        def finish(self, *args) -> str | None:
            t = _pc()
            result = super().finish(*args)
            end = _pc()
            acc[monitor] += end - t
            meter.close_cycle(end)
            return result

    return TimedScheduler


def _mark_start(stack: Stack, meter: _Meter) -> None:
    """The cycle starts when the pacing's wait returns (the wake-up; at once in lockstep)."""
    pacing = stack.cycle.pacing
    wait = pacing.wait

    def marked() -> float:
        lateness = wait()
        meter.start = _pc()
        return lateness

    pacing.wait = marked


def _wrap_all(meter: _Meter):
    def wrap(stack: Stack) -> None:
        s = STAGES.index
        drv, cyc, link = stack.driver, stack.cycle, stack.driver.link
        drv.pump = _timed(drv.pump, meter, EMULATOR)
        drv.out.encode_command = _timed(drv.out.encode_command, meter, s("encode"))
        drv.inbound.decode_feedback = _timed(drv.inbound.decode_feedback, meter, s("decode"))
        drv.inbound.slow_decode = {fid: _timed(f, meter, s("decode"))
                                    for fid, f in drv.inbound.slow_decode.items()}
        _retime(link.bus, {"send": (s("bus send"), SENDS), "recv": (s("bus recv"), RECVS)},
                meter)
        link.tap = _timed(link.tap, meter, s("frame tap"))
        _retime(cyc.estimator, {"update": (s("estimate"), -1), "predict": (s("estimate"), -1)},
                meter)
        cyc.calibrate = _timed(cyc.calibrate, meter, s("estimate"))
        _retime(cyc.controller, {"step": (s("control+saturate"), -1)}, meter)
        _retime(cyc.interlocks, {"check": (s("interlocks"), -1)}, meter)
        cyc.publish = _timed(cyc.publish, meter, s("publish record"))
    return wrap


def _wrap_pump(meter: _Meter):
    def wrap(stack: Stack) -> None:
        stack.driver.pump = _timed(stack.driver.pump, meter, EMULATOR)
    return wrap


def _one(kind: str, seconds: float) -> dict[str, Any]:
    n = round(seconds / 1e-3)
    meter = _Meter(n + 1)
    wrap = _wrap_all(meter) if kind == "breakdown" else _wrap_pump(meter)
    stack = build(seconds, _timing_scheduler(meter), wrap)
    try:
        _mark_start(stack, meter)
        if kind == "breakdown":
            _retime(stack.reference, {"sample": (STAGES.index("reference"), -1)}, meter)
        meter.reset()
        gc.collect()
        result, wall = stack.run_cycles()
    finally:
        stack.close()
    if result.stop is not None:
        raise RuntimeError(f"bench cycle: the run stopped: {result.stop}")
    rows = [np.frombuffer(r, dtype=np.int64, count=meter.n) for r in meter.rows]
    return {"rows": rows, "cycles": meter.n, "wall_s": wall}


def run(seconds: float, rounds: int) -> dict[str, Any]:
    """`rounds` alternating pairs of lockstep runs of `seconds` of enabled cycles each."""
    breakdown_runs, total_runs = [], []
    for r in range(rounds):
        order = ("breakdown", "total") if r % 2 == 0 else ("total", "breakdown")
        for kind in order:
            (breakdown_runs if kind == "breakdown" else total_runs).append(_one(kind, seconds))
    cat = lambda runs, j: np.concatenate([x["rows"][j] for x in runs])  # noqa: E731
    stages = {name: percentiles_us(cat(breakdown_runs, j)) for j, name in enumerate(STAGES)}
    b_total = cat(breakdown_runs, SLOTS)
    b_sum = sum(cat(breakdown_runs, j) for j in range(len(STAGES)))
    stages["loop (other)"] = percentiles_us(b_total - b_sum)
    total = percentiles_us(cat(total_runs, SLOTS))
    emulator = percentiles_us(cat(total_runs, EMULATOR))
    send = stages["bus send"]
    cycles = sum(x["cycles"] for x in breakdown_runs)
    sends = float(cat(breakdown_runs, SENDS).sum()) / cycles
    recvs = float(cat(breakdown_runs, RECVS).sum()) / cycles
    breakdown_total = percentiles_us(b_total)
    return {
        "seconds": seconds,
        "rounds": rounds,
        "cycles_per_run": breakdown_runs[0]["cycles"],
        "stages_us": stages,
        "breakdown_total_us": breakdown_total,
        "total_us": total,
        "emulator_us": emulator,
        "instrumentation_us": round(breakdown_total["median"] - total["median"], 3),
        "other_without_instrumentation_median_us": round(
            stages["loop (other)"]["median"] - (breakdown_total["median"] - total["median"]), 3),
        "sends_per_cycle": round(sends, 3),
        "recvs_per_cycle": round(recvs, 3),
        "bus_send_share_of_budget": round(send["median"] / BUDGET_MEDIAN_US, 3),
        "bus_share_of_total": round((send["median"] + stages["bus recv"]["median"])
                                    / total["median"], 3),
        "total_without_bus_send_median_us": round(total["median"] - send["median"], 3),
        "wall_s": {"breakdown": median([x["wall_s"] for x in breakdown_runs]),
                   "total": median([x["wall_s"] for x in total_runs])},
        "budgets": [
            budget("host cycle median", total["median"], BUDGET_MEDIAN_US, "<=", "µs"),
            budget("host cycle p99", total["p99"], BUDGET_P99_US, "<=", "µs"),
        ],
    }
