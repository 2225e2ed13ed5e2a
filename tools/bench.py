#!/usr/bin/env python3
"""tools/bench: the project's performance figures, each against a baseline measured in the same run.

Parts (all by default, or one with --part):

  codec     fast codec vs cantools (tools/bench_codec.py), budget cantools/fast >= 5
  cycle     per-cycle host work of the lockstep stack, by stage; budget median <= 25 µs,
            p99 <= 60 µs
  realtime  `rig run` (dashboard and recorder on) vs a bare loop on the same Scheduler,
            alternated; budget miss fraction <= 1.5x, lateness p99 within 50 µs
  helpers   the same `rig run` with dashboard and recorder on vs off, alternated; same budgets
  lockstep  full stack and emulator alone as multiples of real time; budget >= 10x, >= 20x
  growth    1-minute vs 10-minute lockstep run: per-cycle time ratio <= 1.1, no memory growth
  compare   `rig compare` wall time, budget < 60 s

The machine is shared and noisy: A and B alternate and medians are compared. Prints a table
per part and a budget table, writes every figure to --json (default bench.json). Exit status
0 when every budget is met, 3 when one is missed, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rich.console import Console

from benchlib import report

PARTS = ("codec", "cycle", "realtime", "helpers", "lockstep", "growth", "compare")
EXIT_OVER_BUDGET = 3


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    """Durations of every part: full, or tiny with --quick."""
    if args.quick:
        return {"codec": (3, 20), "cycle": (0.5, 1), "realtime": (2.0, 1), "helpers": (2.0, 1),
                "lockstep": (0.5, 1), "growth": (0.3, 3.0), "compare": True}
    return {"codec": (15, 2000), "cycle": (args.cycle_seconds, 3),
            "realtime": (args.seconds, args.pairs), "helpers": (args.seconds, args.pairs),
            "lockstep": (10.0, 3),
            "growth": (60.0, 600.0), "compare": False}


def _run_part(name: str, settings: Any) -> dict[str, Any]:
    if name == "codec":
        from benchlib import codec
        return codec.run(*settings)
    if name == "cycle":
        from benchlib import cycle
        return cycle.run(*settings)
    if name == "realtime":
        from benchlib import realtime
        return realtime.run(*settings)
    if name == "helpers":
        from benchlib import realtime
        return realtime.run_helpers(*settings)
    if name == "lockstep":
        from benchlib import lockstep
        return lockstep.run(*settings)
    if name == "growth":
        from benchlib import growth
        return growth.run(*settings)
    from benchlib import compare
    return compare.run(settings)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="tools/bench", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1])
    parser.add_argument("--part", choices=PARTS, action="append",
                        help="run only this part (repeatable; default: all)")
    parser.add_argument("--quick", action="store_true", help="tiny durations, for a smoke test")
    parser.add_argument("--json", type=Path, default=Path("bench.json"), metavar="PATH",
                        help="write every figure here (default bench.json)")
    parser.add_argument("--seconds", type=float, default=20.0,
                        help="realtime: seconds per run (default 20)")
    parser.add_argument("--pairs", type=int, default=3,
                        help="realtime: alternated pairs (default 3)")
    parser.add_argument("--cycle-seconds", type=float, default=30.0,
                        help="cycle: seconds of lockstep cycles per run (default 30)")
    args = parser.parse_args(argv)
    if not args.seconds > 0 or args.pairs < 1 or not args.cycle_seconds > 0:
        parser.error("--seconds and --cycle-seconds must be > 0 and --pairs at least 1")
    parts = [p for p in PARTS if p in (args.part or PARTS)]
    settings = _settings(args)
    console = Console()
    doc: dict[str, Any] = {
        "command": "tools/bench " + shlex.join(sys.argv[1:] if argv is None else argv),
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "host": {"python": platform.python_version(), "cpus": os.cpu_count(),
                 "load_average": list(os.getloadavg()), "machine": platform.machine()},
        "quick": args.quick,
        "parts": {},
    }
    for name in parts:
        console.print(f"[bold]bench: {name}[/] ...")
        t0 = time.perf_counter()
        result = _run_part(name, settings[name])
        result["bench_wall_s"] = round(time.perf_counter() - t0, 2)
        result["ok"] = all(b["ok"] for b in result["budgets"])
        doc["parts"][name] = result
        console.print(report.part_table(name, result))
    doc["ok"] = all(p["ok"] for p in doc["parts"].values())
    console.print(report.budget_table(doc))
    args.json.write_text(json.dumps(doc, indent=2) + "\n")
    console.print(f"figures written to {args.json}")
    return 0 if doc["ok"] else EXIT_OVER_BUDGET


if __name__ == "__main__":
    sys.exit(main())
