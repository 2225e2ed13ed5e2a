"""Time one 1 ms period of the plant (10 RK4 steps at dt = 0.1 ms) for the shipped sets.

The emulator advances the plant once or twice per 1 ms cycle, so the cost of a period decides
how much of the cycle the emulator leaves to the bus and the host. Timing is a tool, not a test:
the machine is shared and noisy, so each case reports the median and the best of several runs.

    /work/venv/bin/python tools/bench_plant.py [--periods N] [--repeats R]
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import statistics
import time

from rig.plant import Plant, PlantParams, load_plant

PERIOD = 1e-3


def time_periods(params: PlantParams, periods: int, split: bool) -> float:
    """Seconds per period, driving a 2 Hz ±2 V sine (piston in mid-stroke, valve moving)."""
    plant = Plant(params)
    inputs = [2.0 * math.sin(2.0 * math.pi * 2.0 * k * PERIOD) for k in range(periods)]
    advance = plant.advance
    start = time.perf_counter()
    if split:  # the emulator's lockstep pattern: sample-to-actuation dead time, then the rest
        for u in inputs:
            advance(u, 0.3e-3)
            advance(u, 0.7e-3)
    else:
        for u in inputs:
            advance(u, PERIOD)
    return (time.perf_counter() - start) / periods


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    bench = load_plant("bench")
    cases = [
        ("paper (ideal valve)", load_plant("paper"), False),
        ("bench valve only", dataclasses.replace(bench, coulomb=0.0, delay_s=0.0), False),
        ("bench (valve+friction+delay)", bench, False),
        ("bench, 0.3 + 0.7 ms calls", bench, True),
    ]
    gc.disable()
    print(f"{'case':30s} {'median µs':>10s} {'best µs':>9s} {'µs/step':>8s} {'× real time':>12s}")
    for label, params, split in cases:
        runs = [time_periods(params, args.periods, split) for _ in range(args.repeats)]
        med, best = statistics.median(runs), min(runs)
        print(f"{label:30s} {med * 1e6:10.1f} {best * 1e6:9.1f} {med * 1e6 / 10:8.2f} "
              f"{PERIOD / med:12.0f}")
    gc.enable()


if __name__ == "__main__":
    main()
