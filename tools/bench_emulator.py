#!/usr/bin/env python3
"""How fast the emulator runs in lockstep, per 1 ms period, and as a multiple of real time.

Rows: the plant alone (one period as the emulator integrates it: dead time with the old valve
value, then the rest with the new one), the whole emulator step as the host drives it
(serve_pending after SYNC and after COMMAND on a python-can virtual bus: receive, decode,
plant, sensors with noise, encode, send FEEDBACK and the slow frames), and the whole lockstep
loop including a minimal host (send SYNC, drain FEEDBACK, send COMMAND). Each figure is the
median of several repeats, because the machine is shared and noisy (docs/architecture.md,
"Measured on these machines").

    python tools/bench_emulator.py [--cycles 3000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import gc
import math
import statistics
import time

import can

from rig.emulator import Emulator, EmulatorConfig
from rig.plant import Plant, load_plant
from rig.protocol import load_protocol

PERIOD = 0.001
DEAD = 0.0003


def bench_plant(name: str, cycles: int) -> float:
    """µs per period of the plant alone."""
    plant = Plant(load_plant(name))
    u_prev = 0.0
    voltages = [3.0 * math.sin(0.01 * k) for k in range(cycles)]
    t0 = time.perf_counter()
    for u in voltages:
        plant.advance(u_prev, DEAD)
        plant.advance(u, PERIOD - DEAD)
        u_prev = u
    return (time.perf_counter() - t0) / cycles * 1e6


def bench_emulator(name: str, cycles: int, channel: str) -> tuple[float, float]:
    """(µs per period inside serve_pending, µs per period of the whole lockstep loop)."""
    p = load_protocol()
    host = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    node = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        emu = Emulator(node, EmulatorConfig(plant=name, mode="lockstep", seed=1), protocol=p)
        syncs = [can.Message(arbitration_id=p.sync.frame_id, data=p.sync.encode(c),
                             is_extended_id=False) for c in range(16)]
        command = can.Message(arbitration_id=p.command.frame_id, data=bytes(4),
                              is_extended_id=False)
        datas = [p.command.encode(round(3.0 * math.sin(0.01 * k) / 0.00075) * 0.00075, 1, 0,
                                  k % 16) for k in range(cycles)]
        serve, send, recv = emu.serve_pending, host.send, host.recv
        perf = time.perf_counter
        inside = 0.0
        t0 = perf()
        for k in range(cycles):
            send(syncs[k % 16])
            a = perf()
            serve()
            inside += perf() - a
            while recv(0.0) is not None:
                pass
            command.data = datas[k]
            send(command)
            a = perf()
            serve()
            inside += perf() - a
        total = perf() - t0
        if emu.state_name != "ENABLED" or emu.feedbacks_sent != cycles:
            raise SystemExit(f"bench_emulator: the run went wrong: {emu.state_name}, "
                             f"{emu.feedbacks_sent} feedbacks for {cycles} cycles")
        return inside / cycles * 1e6, total / cycles * 1e6
    finally:
        host.shutdown()
        node.shutdown()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rows = []
    gc.collect()
    gc.disable()
    try:
        for name in ("paper", "bench"):
            plant = [bench_plant(name, args.cycles) for _ in range(args.repeats)]
            runs = [bench_emulator(name, args.cycles, f"bench-{name}-{i}")
                    for i in range(args.repeats)]
            rows.append((f"plant alone ({name})", statistics.median(plant)))
            rows.append((f"emulator step, serve_pending ({name})",
                         statistics.median(r[0] for r in runs)))
            rows.append((f"lockstep loop with minimal host ({name})",
                         statistics.median(r[1] for r in runs)))
    finally:
        gc.enable()
    width = max(len(r[0]) for r in rows)
    print(f"{'per 1 ms period':<{width}}  {'µs':>8}  {'× real time':>11}")
    for label, us in rows:
        print(f"{label:<{width}}  {us:8.1f}  {PERIOD * 1e6 / us:11.1f}")
    print(f"({args.cycles} cycles, median of {args.repeats}; bench plant = 100 Hz valve, "
          "0.2 ms delay, Coulomb friction)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
