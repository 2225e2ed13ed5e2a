"""`rig compare` wall time: rig.compare.main(out_dir, quick, jobs=0) in a fresh process."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from typing import Any

from benchlib.stats import budget

BUDGET_S = 60.0
_UNAVAILABLE = 97

_CHILD = """
import sys, time
from pathlib import Path
try:
    from rig.compare import main
except ImportError as exc:
    print(f"rig.compare.main cannot be imported: {exc}", file=sys.stderr)
    sys.exit(97)
t0 = time.perf_counter()
code = main(out_dir=Path(sys.argv[1]), quick=sys.argv[2] == "1", jobs=0)
print(f"BENCH_WALL {time.perf_counter() - t0!r} {code}")
"""


def run(quick: bool) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="rig-bench-compare-") as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", _CHILD, tmp, "1" if quick else "0"],
                              capture_output=True, text=True, timeout=1800, check=False)
        process_wall = time.perf_counter() - t0
    if proc.returncode == _UNAVAILABLE:
        return {"available": False, "reason": proc.stderr.strip().splitlines()[-1],
                "quick": quick, "budgets": []}
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("BENCH_WALL ")]
    if not lines:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"available": False, "reason": f"rig compare failed (exit {proc.returncode}): "
                f"{tail}", "quick": quick, "budgets": []}
    _, wall, code = lines[-1].split()
    wall_s = float(wall)
    return {
        "available": True,
        "quick": quick,
        "wall_s": round(wall_s, 2),
        "process_wall_s": round(process_wall, 2),
        "exit_code": int(code),
        "budgets": [] if quick else [budget("rig compare wall time", wall_s, BUDGET_S, "<", "s")],
    }
