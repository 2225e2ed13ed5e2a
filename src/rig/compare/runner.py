"""Executes the study's runs through the full stack, in a pool of spawned workers.

Every run is `rig.host.run.run_experiment` on the embedded rig: the host cycle and the emulator on
the in-process virtual bus, lockstep, seeded — the same code `rig run --lockstep` executes, so
there is no second simulation loop to disagree with the stack. Unrecorded runs go to a 'spawn'
Pool (longest first, so the two cores finish together). Recorded runs need the recorder, a child
process, and a Pool's workers are daemonic and may not have children: the parent runs those
itself while the pool works.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Iterable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

from rig.compare.analysis import control_effort, disturbance_estimate
from rig.compare.study import Task
from rig.config import parse_experiment, parse_rig
from rig.control.gains import resolve_gains
from rig.errors import Interrupted
from rig.host.run import (
    RunRequest,
    run_experiment,
    sigint_blocked_for_children,
    stopped_by_signal,
)
from rig.host.rundir import RunFolder
from rig.plant import load_plant

# What compare.json keeps of each run's summary.json (the rest stays in OUT/runs/<name>/).
SUMMARY_KEYS = ("metrics", "saturation", "timing", "exit", "safety", "warnings", "cycles",
                "duration_s", "requested_duration_s", "plant", "model", "gain_set", "exception")


def run_task(task: Task, runs_dir: Path) -> dict[str, Any]:
    """Build and execute one run; returns its summary subset, wall time and recorded analysis."""
    source = f"rig compare: {task.name}"
    rig = parse_rig(task.rig_table(), source)
    experiment = parse_experiment(task.experiment_table(), source)
    out_dir = runs_dir / task.name
    started = time.perf_counter()
    summary = run_experiment(RunRequest(rig=rig, experiment=experiment, lockstep=True,
                                        record=task.record, quiet=True, out_dir=out_dir,
                                        # `rig compare` owns runs/: its --out was checked.
                                        overwrite=True))
    wall = time.perf_counter() - started
    result: dict[str, Any] = {
        "name": task.name,
        "wall_s": wall,
        "summary": {k: summary[k] for k in SUMMARY_KEYS if k in summary},
    }
    if task.record:
        result["analysis"] = _analyse(task, out_dir, rig.cycle.period_s)
    return result


def _analyse(task: Task, out_dir: Path, period_s: float) -> dict[str, Any]:
    path = RunFolder(out_dir).cycles
    try:
        cycles = np.load(path)
    except (OSError, ValueError) as exc:
        return {"error": f"{path}: {exc}"}
    analysis: dict[str, Any] = {"control": control_effort(cycles, task.metrics_start_s,
                                                          period_s)}
    if task.disturbance is not None and task.controller == "absmc":
        b0_floor = resolve_gains("absmc", task.config.gain_set)["b0_floor"]
        analysis["disturbance"] = disturbance_estimate(
            cycles, task.metrics_start_s, period_s, load_plant(task.config.plant),
            load_plant("paper"), b0_floor)
    return analysis


def _run_packed(args: tuple[Task, Path]) -> dict[str, Any]:
    """A pool worker's task. A signal during its run (the pool's terminate() after Ctrl-C in
    the parent) stopped the run safely; then the worker ends too, or terminate() would wait
    for it forever."""
    result = run_task(*args)
    if stopped_by_signal(result.get("summary")) is not None:
        raise SystemExit(1)
    return result


def execute_all(tasks: Iterable[Task], runs_dir: Path, jobs: int,
                progress: Callable[[dict[str, Any], int, int], None] | None = None,
                ) -> dict[str, dict[str, Any]]:
    """Run every task; jobs <= 1 runs them one after the other in this process."""
    tasks = list(tasks)
    recorded = [t for t in tasks if t.record]
    plain = sorted((t for t in tasks if not t.record), key=lambda t: -t.duration_s)
    results: dict[str, dict[str, Any]] = {}
    total = len(tasks)

    def done(result: dict[str, Any]) -> None:
        results[result["name"]] = result
        if progress is not None:
            progress(result, len(results), total)
        signum = stopped_by_signal(result.get("summary"))
        if signum is not None:  # Ctrl-C or SIGTERM ended a run: it ends the study too
            raise Interrupted(signum)

    if jobs <= 1:
        for task in recorded + plain:
            done(run_task(task, runs_dir))
        return results
    ctx = multiprocessing.get_context("spawn")
    # The workers never see the terminal's Ctrl-C (it would be a traceback in each): this
    # process does, and ends the pool (its workers' runs stop safely on the SIGTERM).
    with ExitStack() as stack:  # the pool is ended even by a SIGINT noted while it starts
        with sigint_blocked_for_children():
            pool = stack.enter_context(ctx.Pool(jobs))
        pending = pool.imap_unordered(_run_packed, [(t, runs_dir) for t in plain], chunksize=1)
        for task in recorded:
            done(run_task(task, runs_dir))
        for result in pending:
            done(result)
    return results
