#!/usr/bin/env python3
"""Time the compiled per-cycle codec against cantools, in one run, alternating A and B.

Why this exists: rig.protocol compiles its own encode/decode because cantools' cost (~6 µs per
encode, ~2 µs per decode) is a visible share of the 1 ms cycle. This script keeps that claim
honest. The machine is shared and noisy, so absolute figures move from run to run; the two
codecs are therefore timed in alternation (A, B, A, B ... in every round, the order flipped
each round) and compared by the median of per-round figures, so both see the same noise.

Exit status: 0 when every cantools/fast ratio meets the budget (5 by default), 3 when one does
not, 2 for bad arguments (argparse). `--quick` runs tiny counts, for a smoke test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import timeit
from pathlib import Path
from typing import Any

import cantools
from rich.console import Console
from rich.table import Table

from rig.protocol import default_dbc_path, load_protocol

BUDGET_RATIO = 5.0
EXIT_OVER_BUDGET = 3

# Representative per-cycle values (physical units, the codec's argument order).
SAMPLES: dict[str, tuple[float, ...]] = {
    "SYNC": (5,),
    "COMMAND": (1.5, 1, 0, 3),
    "FEEDBACK": (0.0123, 1.05e7, 4.2e6, 3, 1, 0, 0, 0),
}


def _cases() -> list[tuple[str, str, timeit.Timer, timeit.Timer]]:
    """(frame, op, fast timer, cantools timer) for every frame and operation timed.

    Each pair is checked to give the same result before anything is timed: a fast codec that
    disagrees with cantools is a bug, not a speed-up.
    """
    protocol = load_protocol()
    db = cantools.database.load_file(str(default_dbc_path()), database_format="dbc")
    cases = []
    for name, values in SAMPLES.items():
        codec = protocol[name]
        message = db.get_message_by_name(name)
        frame = codec.encode(*values)
        named = dict(zip(codec.signal_names, values, strict=True)) | {"CRC": frame[-1]}
        if message.encode(named) != frame:
            raise SystemExit(f"bench_codec: {name}: fast encode differs from cantools")
        decoded = message.decode(frame, decode_choices=False)
        if codec.decode_dict(frame) != {k: v for k, v in decoded.items() if k != "CRC"}:
            raise SystemExit(f"bench_codec: {name}: fast decode differs from cantools")
        args = ", ".join(repr(v) for v in values)
        cases.append((
            name, "encode",
            timeit.Timer(f"f({args})", globals={"f": codec.encode}),
            timeit.Timer("f(d)", globals={"f": message.encode, "d": named}),
        ))
        cases.append((
            name, "decode",
            timeit.Timer("f(b)", globals={"f": codec.decode, "b": frame}),
            timeit.Timer("f(b)", globals={"f": message.decode, "b": frame}),
        ))
    return cases


def _per_call_us(timer: timeit.Timer, number: int) -> float:
    return timer.timeit(number) / number * 1e6


def run(rounds: int, number: int) -> dict[str, Any]:
    """Median µs per call of each codec over `rounds` alternating rounds of `number` calls.

    Each side is timed as a plain call statement with its arguments bound as constants or
    globals (no wrapping closure), which is how the cycle calls the fast codec.
    """
    cases = _cases()
    samples: dict[tuple[str, str], tuple[list[float], list[float]]] = {
        (frame, op): ([], []) for frame, op, _, _ in cases
    }
    for r in range(rounds):
        for frame, op, fast, slow in cases:
            fast_times, slow_times = samples[(frame, op)]
            if r % 2 == 0:
                fast_times.append(_per_call_us(fast, number))
                slow_times.append(_per_call_us(slow, number))
            else:
                slow_times.append(_per_call_us(slow, number))
                fast_times.append(_per_call_us(fast, number))
    results = []
    for (frame, op), (fast_times, slow_times) in samples.items():
        fast_us = statistics.median(fast_times)
        cantools_us = statistics.median(slow_times)
        results.append({
            "frame": frame,
            "op": op,
            "fast_us": fast_us,
            "cantools_us": cantools_us,
            "ratio": cantools_us / fast_us,
        })
    return {
        "rounds": rounds,
        "number": number,
        "budget_ratio": BUDGET_RATIO,
        "python": sys.version.split()[0],
        "cantools": cantools.__version__,
        "results": results,
        "ok": all(r["ratio"] >= BUDGET_RATIO for r in results),
    }


def _table(report: dict[str, Any]) -> Table:
    table = Table(
        title=f"codec per call, median of {report['rounds']} rounds x {report['number']} calls",
    )
    for column in ("frame", "op", "fast µs", "cantools µs", "cantools/fast"):
        table.add_column(column, justify="left" if column in ("frame", "op") else "right")
    for r in report["results"]:
        ratio = f"{r['ratio']:.1f}"
        if r["ratio"] < report["budget_ratio"]:
            ratio = f"[bold red]{ratio}[/]"
        table.add_row(r["frame"], r["op"], f"{r['fast_us']:.3f}", f"{r['cantools_us']:.3f}", ratio)
    return table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15, help="alternating rounds (default 15)")
    parser.add_argument("--number", type=int, default=2000, help="calls per round (default 2000)")
    parser.add_argument("--quick", action="store_true", help="tiny counts, for a smoke test")
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write the figures here")
    args = parser.parse_args(argv)
    rounds, number = (3, 20) if args.quick else (args.rounds, args.number)
    if rounds < 1 or number < 1:
        parser.error("--rounds and --number must be at least 1")
    report = run(rounds, number)
    console = Console()
    console.print(_table(report))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    if not report["ok"]:
        console.print(f"[bold red]over budget: a ratio is below {BUDGET_RATIO:g}[/]")
        return EXIT_OVER_BUDGET
    console.print(f"every ratio >= {BUDGET_RATIO:g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
