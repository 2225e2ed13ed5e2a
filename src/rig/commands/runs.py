"""`rig runs [DIR]`: the run folders under DIR as a table, newest first.

An operator after a day on the bench wants to find the run that went wrong, or the best one,
without opening twenty summary.json files. A folder without a summary (a host killed with
SIGKILL, a run still going) is listed too, as "no summary", so nothing recorded is hidden.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from rig.errors import RigError
from rig.host.rundir import RunFolder
from rig.host.summary import RunSummary, SummaryError


@dataclass(frozen=True)
class RunRow:
    """One run folder, as the table shows it."""

    path: Path
    started: datetime
    experiment: str
    controller: str
    rig: str
    exit: str
    m_e_mm: float | None
    misses: int | None


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _row(folder: Path) -> RunRow | None:
    """The folder's row; None for a folder that holds no run's files at all."""
    run = RunFolder(folder)
    if not run.summary.is_file():
        if not run.has_recording():
            return None
        mtime = datetime.fromtimestamp(folder.stat().st_mtime, timezone.utc)
        return RunRow(folder, mtime, "?", "?", "?", "no summary", None, None)
    try:
        s = RunSummary.read(run.summary)
    except SummaryError:
        s = RunSummary()
    started = s.started_at
    if started is None:  # not a summary, or one without its start: the file's time
        mtime = datetime.fromtimestamp(run.summary.stat().st_mtime, timezone.utc)
        return RunRow(folder, mtime, "?", "?", "?", "unreadable summary", None, None)
    misses = _number(s.timing.deadline_misses if s.timing else None)
    return RunRow(folder, started, _text(s.experiment), _text(s.controller), _rig_name(run, s),
                  _text(s.exit), _number(s.metrics.m_e_mm if s.metrics else None),
                  None if misses is None else int(misses))


def _text(value: Any) -> str:
    return "?" if value is None else str(value)


def _rig_name(run: RunFolder, summary: RunSummary) -> str:
    """The rig profile's name from config.json, else the bus it ran on."""
    try:
        return str(run.read_json(RunFolder.CONFIG)["rig"]["name"])
    except (OSError, ValueError, KeyError, TypeError):
        return _text(summary.bus)


def list_runs(root: Path) -> list[RunRow]:
    """Every run folder directly under `root`, newest first."""
    if not root.is_dir():
        raise RigError(f"{root}: no such folder")
    rows = [r for f in root.iterdir() if f.is_dir() and (r := _row(f)) is not None]
    return sorted(rows, key=lambda r: r.started, reverse=True)


def print_runs(rows: list[RunRow], root: Path) -> None:
    """The table on the terminal (rich)."""
    from rich import box
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"runs in {root}, newest first (times UTC)", title_justify="left",
                  box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True)
    table.add_column("started", no_wrap=True)
    table.add_column("folder", overflow="fold")
    for column in ("experiment", "controller", "rig", "exit"):
        table.add_column(column, overflow="fold")
    table.add_column("M_e mm", justify="right", no_wrap=True)
    table.add_column("misses", justify="right", no_wrap=True)
    for r in rows:
        style = None if r.exit == "completed" else "yellow"
        table.add_row(r.started.astimezone(timezone.utc).strftime("%m-%d %H:%M:%S"),
                      r.path.name, r.experiment, r.controller, r.rig, r.exit,
                      "–" if r.m_e_mm is None else f"{r.m_e_mm:.3f}",
                      "–" if r.misses is None else str(r.misses), style=style)
    Console().print(table if rows else f"no run folders in {root}")


def add_subparser(subparsers) -> None:
    """`rig runs` on the command line."""
    parser = subparsers.add_parser("runs", help="the run folders in a folder, newest first")
    parser.add_argument("dir", nargs="?", default="runs", help="folder of runs (default: runs)")
    parser.set_defaults(func=_cmd_runs)


def _cmd_runs(args) -> int:
    root = Path(args.dir)
    print_runs(list_runs(root), root)
    return 0
