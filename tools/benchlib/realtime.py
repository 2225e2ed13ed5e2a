"""Real time: `rig run` on the embedded simulated rig against a bare loop on the same Scheduler.

A: `rig run` (real-time mode, emulator thread in-process, recorder process, dashboard process)
under a pseudo-terminal, so the dashboard really renders (`rig run` shows it only when stdin
and stdout are terminals); the bytes it drew are counted. B: a process that runs the same
Scheduler with the same settings and does nothing in the cycle. They alternate (A B, B A, ...),
each for the same number of seconds, and both report the Scheduler's own DeadlineMonitor
figures, so the comparison is like for like. The machine's tail moves 10-100x between runs
(docs/architecture.md, "Measured on these machines"), which is why only alternated pairs are
compared.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import pty
import struct
import subprocess
import sys
import tempfile
import termios
import threading
from pathlib import Path
from typing import Any

from benchlib.stats import budget, median, ratio
from rig.host.rundir import RunFolder
from rig.host.summary import Recording, RunSummary, Timing

TOOLS = Path(__file__).resolve().parents[1]
BUDGET_MISS_RATIO = 1.5
BUDGET_P99_DELTA_US = 50.0
TERMINAL = (40, 120)  # rows, columns


def bare_loop(seconds: float) -> dict[str, Any]:
    """The Scheduler of the embedded rig's profile, pacing a cycle that does nothing, with the
    profile's real-time set-up (as `rig run` applies it) so the two differ only in the work."""
    from rig.config import load_rig
    from rig.host.scheduler import Scheduler, apply_realtime, restore_realtime

    rig = load_rig(None)
    c, rt = rig.cycle, rig.realtime
    sch = Scheduler(c.period_s, c.spin_s, c.policy, c.max_consecutive_misses,
                    c.max_misses_per_s, False)
    n = round(seconds / c.period_s)
    stop = None
    report = apply_realtime(rt.priority, rt.cpu, rt.lock_memory, rt.freeze_gc) \
        if rt.enabled else None
    try:
        sch.start()
        while sch.cycle < n:
            lateness = sch.wait()
            stop = sch.finish(lateness, -1.0, 0.0, 0.0)
            if stop is not None:
                break
    finally:
        if report is not None:
            restore_realtime(report)
    return {"timing": sch.monitor.summary(), "cycles": sch.monitor.cycles, "stop": stop,
            "realtime": report.as_dict() if report is not None else None}


def _run_bare(seconds: float) -> dict[str, Any]:
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); "
            "from benchlib.realtime import bare_loop; "
            "print(json.dumps(bare_loop(float(sys.argv[2]))))")
    out = subprocess.run([sys.executable, "-c", code, str(TOOLS), repr(seconds)],
                         capture_output=True, text=True, timeout=seconds * 3 + 60, check=True)
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    return {"cycles": doc["cycles"], "stop": doc["stop"], "realtime": doc["realtime"],
            **_figures(Timing.from_dict(doc["timing"]))}


def _figures(timing: Timing) -> dict[str, Any]:
    lat = timing.lateness_us
    return {"miss_fraction": timing.miss_fraction, "misses": timing.deadline_misses,
            "lateness_p50_us": lat.p50, "lateness_p99_us": lat.p99,
            "lateness_p999_us": lat.p999, "lateness_max_us": lat.max}


def _run_rig(seconds: float, out_dir: Path, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    """`rig run` on a pty of TERMINAL size; returns the summary's figures and what was drawn."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", *TERMINAL, 0, 0))
    env = dict(os.environ, TERM="xterm-256color", COLUMNS=str(TERMINAL[1]),
               LINES=str(TERMINAL[0]))
    cmd = [sys.executable, "-m", "rig.cli", "run", "--duration", repr(seconds),
           "--out", str(out_dir), *extra]
    drawn = bytearray()

    def drain() -> None:  # the child blocks when the pty fills: read everything it writes
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:
                return
            if not chunk:
                return
            drawn.extend(chunk)

    proc = subprocess.Popen(cmd, stdin=slave, stdout=slave, stderr=slave, env=env,
                            start_new_session=True)
    os.close(slave)
    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        code = proc.wait(timeout=seconds * 3 + 120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(timeout=5.0)
        os.close(master)
    summary_path = RunFolder(out_dir).summary
    if not summary_path.exists():
        tail = drawn[-400:].decode(errors="replace")
        raise RuntimeError(f"bench realtime: rig run exited {code} without a summary: {tail}")
    summary = RunSummary.read(summary_path)
    recording = summary.recording or Recording()
    return {
        "cycles": summary.cycles, "exit": summary.exit, "returncode": code,
        "realtime": summary.realtime.to_dict() if summary.realtime else None,
        **_figures(summary.timing),
        "dashboard_bytes": len(drawn),
        "dashboard_rendered": b"\x1b[" in drawn and len(drawn) > 1000,
        "dashboard_exit": recording.dashboard_exit,
        "recorder_exit": recording.recorder_exit,
        "compute_p50_us": summary.timing.compute_us.p50,
        "compute_p99_us": summary.timing.compute_us.p99,
    }


KEYS = ("miss_fraction", "lateness_p50_us", "lateness_p99_us", "lateness_p999_us")


def _alternate(pairs: int, kinds: tuple[str, str], one) -> dict[str, list[dict[str, Any]]]:
    """`pairs` rounds of the two kinds, alternated (A B, B A, ...); `one(kind, i)` runs one."""
    runs: dict[str, list[dict[str, Any]]] = {kind: [] for kind in kinds}
    for i in range(pairs):
        for kind in kinds if i % 2 == 0 else kinds[::-1]:
            runs[kind].append(one(kind, i))
    return runs


def _compare(runs: dict[str, list[dict[str, Any]]], miss_name: str,
             p99_name: str) -> dict[str, Any]:
    """Each kind's runs and medians, A's ratios to B, the pairs' p99 difference and the two
    budgets (A and B in the order of `runs`)."""
    a, b = runs
    med = {kind: {k: median([r[k] for r in runs[kind]]) for k in KEYS} for kind in (a, b)}
    ratios = {k: ratio(med[a][k], med[b][k]) for k in KEYS}
    miss_value = ratios["miss_fraction"]
    if med[b]["miss_fraction"] == 0:  # no misses to compare with: only none is as good
        miss_value = 0.0 if med[a]["miss_fraction"] == 0 else math.inf
    p99_delta = median([x["lateness_p99_us"] - y["lateness_p99_us"]
                        for x, y in zip(runs[a], runs[b], strict=True)])
    return {
        f"{a}_runs": runs[a],
        f"{b}_runs": runs[b],
        a: med[a],
        b: med[b],
        "ratios": ratios,
        "p99_delta_us": p99_delta,
        "budgets": [
            budget(miss_name, miss_value, BUDGET_MISS_RATIO, "<=", "×"),
            budget(p99_name, p99_delta, BUDGET_P99_DELTA_US, "<=", "µs"),
        ],
    }


def run(seconds: float, pairs: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="rig-bench-rt-") as tmp:
        runs = _alternate(pairs, ("rig", "bare"), lambda kind, i: (
            _run_rig(seconds, Path(tmp) / f"run-{i}") if kind == "rig" else _run_bare(seconds)))
    return {
        "seconds": seconds,
        "pairs": pairs,
        **_compare(runs, "miss fraction rig/bare", "lateness p99 rig − bare"),
        "dashboard_rendered": all(r["dashboard_rendered"] for r in runs["rig"]),
    }


HELPERS_OFF = ("--no-dashboard", "--no-record")


def run_helpers(seconds: float, pairs: int) -> dict[str, Any]:
    """The same `rig run` with the dashboard and recorder on and off, alternated.

    The cycle's process is the same in both; only the two reader processes differ. If they
    disturbed the cycle (they read shared memory and never lock, but they share the CPUs), it
    would show here as more misses or a longer tail with them on.
    """
    with tempfile.TemporaryDirectory(prefix="rig-bench-helpers-") as tmp:
        runs = _alternate(pairs, ("on", "off"), lambda kind, i: _run_rig(
            seconds, Path(tmp) / f"{kind}-{i}", () if kind == "on" else HELPERS_OFF))
    return {
        "seconds": seconds,
        "pairs": pairs,
        **_compare(runs, "miss fraction helpers on/off", "lateness p99 on − off"),
    }
