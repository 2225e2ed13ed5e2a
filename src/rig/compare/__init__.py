"""`rig compare`: the paper's comparative study (section 4) through the full stack.

Every reference × PID/SMC/ABSMC × plant/gain pair runs as `rig run --lockstep` would — host cycle
and emulator on the in-process virtual bus, seeded — and the results are laid out like the
paper's Tables 2–5 and Figs 7, 8 and 16 beside its published values (compare.md, compare.json,
and the same tables on the terminal).
"""

from __future__ import annotations

import json
import os
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, NamedTuple

from rich.console import Console

from rig import __version__
from rig.commands import CLI
from rig.compare.findings import all_findings
from rig.compare.margins import compare_margins
from rig.compare.paper import load_paper_results
from rig.compare.render import markdown, print_tables, progress_printer
from rig.compare.runner import execute_all
from rig.compare.study import (
    ACCEL_CAP_S,
    CONFIGS,
    PRIMARY,
    SEED,
    Task,
    build_tasks,
    combined_profile_available,
)
from rig.compare.tables import (
    POSITION_TABLES,
    Section,
    disturbance_sections,
    fig8_section,
    fig16_section,
    gains_section,
    position_section,
    step_section,
    timing_section,
)
from rig.errors import RigError
from rig.host import rundir
from rig.schema import argument

__all__ = ["add_subparser", "main"]


def add_subparser(subparsers) -> None:
    """Add `rig compare` to the `rig` command's subparsers."""
    compare = subparsers.add_parser("compare",
                                    help="the paper's comparative study on the emulator")
    compare.add_argument("--out", default="compare")
    compare.add_argument("--overwrite", action="store_true",
                         help="reuse a non-empty --out: its study and run files are removed")
    compare.add_argument("--quick", action="store_true", help="short runs (for tests)")
    compare.add_argument("--jobs", type=argument(CLI["jobs"]), default=0,
                         help="worker processes (0: all cores)")
    compare.set_defaults(func=_cmd_compare)


def _cmd_compare(args) -> int:
    return main(out_dir=Path(args.out), quick=args.quick, jobs=args.jobs,
                overwrite=args.overwrite)

FALLBACK_NOTE = ("the emulator has no 'combined' load profile yet: the 'sine' profile was "
                 "used, so the load step is missing from this run")


def build_sections(results: dict[str, dict[str, Any]], paper: dict[str, Any], wall_s: float,
                   jobs: int, fallback_note: str | None,
                   margins: dict[str, Any] | None = None) -> list[Section]:
    sections = [position_section(*spec, results, paper) for spec in POSITION_TABLES]
    sections += [step_section(results, paper), fig16_section(results, paper),
                 fig8_section(results, paper),
                 *disturbance_sections(results, paper, fallback_note),
                 gains_section(results, margins), timing_section(results, wall_s, jobs)]
    return sections


def _preamble(n_runs: int, quick: bool, wall_s: float, jobs: int, started: datetime,
              fallback: str | None) -> list[str]:
    """compare.md's opening lines: what ran, how, and where the details are."""
    preamble = [
        f"rig {__version__}, {started.isoformat(timespec='seconds')}: {n_runs} runs "
        f"{'(quick subset, short durations) ' if quick else ''}in {wall_s:.1f} s with "
        f"{jobs} job(s).",
        "Every run is the full stack: host cycle + emulator on the in-process virtual bus, "
        f"lockstep, emulator seed {SEED}, the controllers' model the 'paper' parameter set; "
        f"acceleration records capped at {ACCEL_CAP_S:g} s. Paper values are transcribed in "
        "src/rig/data/paper_results.toml; per-run summaries are in runs/<name>/summary.json.",
    ]
    if fallback:
        preamble.append(f"Note: {fallback}.")
    return preamble


def _run_entry(task: Task, result: dict[str, Any]) -> dict[str, Any]:
    """One run in compare.json: what it was (group, reference, controller, …) and its result."""
    return {
        "group": task.group,
        "reference": task.reference,
        "controller": task.controller,
        "plant": task.config.plant,
        "gain_set": task.config.gain_set,
        "trajectory": task.trajectory,
        "disturbance": task.disturbance,
        "point": task.point,
        **result,
    }


class Study(NamedTuple):
    """What the study ran and what came out, before any table is laid out."""

    tasks: list[Task]
    results: dict[str, dict[str, Any]]
    margins: dict[str, Any]
    started: datetime
    wall_s: float


def _run_study(out_dir: Path, quick: bool, jobs: int, console: Console) -> Study:
    """Every run (into out_dir/runs, progress on `console`) and the gain sets' margins."""
    tasks = build_tasks(quick)
    try:
        (out_dir / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RigError(f"--out {out_dir}: cannot create ({exc.strerror})") from None
    started = datetime.now(timezone.utc)
    t0 = time.perf_counter()
    results = execute_all(tasks, out_dir / "runs", jobs, progress_printer(console))
    margins = compare_margins((PRIMARY,) if quick else CONFIGS, out_dir, jobs)
    return Study(tasks, results, margins, started, time.perf_counter() - t0)


def main(out_dir: Path, quick: bool, jobs: int, overwrite: bool = False) -> int:
    """Run the study into out_dir (compare.md, compare.json, runs/<name>/); 0 when written.

    A non-empty out_dir is refused unless `overwrite`; then its study files go first (each
    run folder's own files go as its run starts).
    """
    from rig.margins import require_control

    require_control("rig compare")  # its margins column: one line, before any run
    out_dir = rundir.prepare(Path(out_dir), overwrite, rundir.COMPARE_FILES)
    jobs = jobs if jobs and jobs > 0 else (os.cpu_count() or 1)
    console = Console(stderr=True)
    paper = load_paper_results()
    fallback = None if combined_profile_available() else FALLBACK_NOTE
    tasks, results, margins, started, wall = _run_study(out_dir, quick, jobs, console)
    findings = all_findings(results, paper)
    sections = build_sections(results, paper, wall, jobs, fallback, margins)
    tasks_by_name = {t.name: t for t in tasks}
    doc = {
        "rig_version": __version__,
        "started": started.isoformat(),
        "quick": quick,
        "jobs": jobs,
        "wall_s": wall,
        "disturbance_profile": "sine" if fallback else "combined",
        "findings": findings,
        "margins": margins,
        "paper": paper,
        "runs": {name: _run_entry(tasks_by_name[name], result)
                 for name, result in sorted(results.items())},
    }
    (out_dir / "compare.json").write_text(json.dumps(doc, indent=2, default=str) + "\n")
    preamble = _preamble(len(tasks), quick, wall, jobs, started, fallback)
    (out_dir / "compare.md").write_text(
        markdown("rig compare — the paper's comparative study on the emulated rig", preamble,
                 sections, findings) + "\n")
    print_tables(sections, findings, Console())
    console.print(f"rig compare: {len(results)} runs in {wall:.1f} s ({jobs} job(s)); wrote "
                  f"{out_dir / 'compare.md'} and {out_dir / 'compare.json'}", highlight=False)
    return 0
