"""The typed summary (rig.host.summary) and the run folder's names (rig.host.rundir.RunFolder).

summary.json is read by other tools, so the type must give back exactly the file a real run
wrote; a summary cut short must read without error; the recorder and `rig runs` must use the
names RunFolder gives.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest

from rig.commands.runs import list_runs
from rig.config import parse_experiment, parse_rig
from rig.host.outcome import RunOutcome, StopKind, StopReason
from rig.host.run import Run, RunRequest
from rig.host.rundir import RUN_FILES, RunFolder
from rig.host.summary import RunSummary, SummaryError, stop_fields


def _rig(channel: str, **limits):
    return parse_rig({"name": "summary-sim", "bus": {"interface": "virtual", "channel": channel},
                      "emulator": {"plant": "bench", "seed": 3}, "limits": limits}, "<test rig>")


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """A folder of two real lockstep runs: a recorded sine that completes, and a step that
    a tight tracking-error limit stops."""
    root = tmp_path_factory.mktemp("runs")
    sine = parse_experiment({"name": "sine", "duration_s": 1.0, "metrics": {"start_s": 0.5}},
                            "<test>")
    step = parse_experiment({"name": "step", "duration_s": 1.0,
                             "trajectory": {"kind": "step", "amplitude_m": 0.01,
                                            "t_step_s": 0.2}}, "<test>")
    Run(RunRequest(rig=_rig("summary-a"), experiment=sine, lockstep=True, out_dir=root / "sine",
                   record=True, quiet=True)).execute()
    Run(RunRequest(rig=_rig("summary-b", tracking_error_max_m=5e-5), experiment=step,
                   lockstep=True, out_dir=root / "step", record=False, quiet=True)).execute()
    return root


@pytest.mark.parametrize("name", ["sine", "step"])
def test_a_real_summary_reads_back_to_the_file(runs, name):
    path = RunFolder(runs / name).summary
    doc = json.loads(path.read_text())
    summary = RunSummary.read(path)
    assert summary.to_dict() == doc
    assert list(summary.to_dict()) == list(doc)  # the keys in the file's order too
    assert summary.cycles == doc["cycles"] > 0
    assert summary.timing.compute_us.p99 == doc["timing"]["compute_us"]["p99"]
    assert summary.conditioner.state == doc["conditioner"]["state"]
    assert {"stop_kind", "stop_signal"} <= set(doc["safety"])  # the keys the type added


def test_the_typed_fields_say_how_the_run_ended(runs):
    done = RunSummary.read(RunFolder(runs / "sine").summary)
    assert done.completed and done.exit == "completed" and done.stop_reason is None
    assert done.metrics.m_e_mm is not None and done.metrics.m_e_mm < 1.0
    assert done.recording.complete is True and done.helpers == {"recorder": "ok"}
    stopped = RunSummary.read(RunFolder(runs / "step").summary)
    assert not stopped.completed
    assert stopped.exit == f"stopped: {stopped.stop_reason}"
    assert stopped.stop_reason.startswith("tracking error")
    assert [t.action for t in stopped.safety.trips] == ["stop"]
    assert stopped.safety.trips[0].cause == stopped.stop_reason
    assert stopped.recording.to_dict() == {}  # not recorded: the recorder said nothing


def test_a_summary_cut_short_reads_with_the_missing_fields_none(runs, tmp_path):
    doc = json.loads(RunFolder(runs / "sine").summary.read_text())
    for key in ("metrics", "timing", "safety", "exit", "started"):
        del doc[key]
    doc["conditioner"] = {"state": "DISABLED"}
    doc["recording"] = [1, 2]  # not a table at all
    doc["added_by_a_later_version"] = {"x": 1}
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(doc))
    summary = RunSummary.read(path)
    assert summary.metrics is None and summary.timing is None and summary.safety is None
    assert summary.exit is None and not summary.completed and summary.stop_reason is None
    assert summary.started_at is None
    assert summary.conditioner.state == "DISABLED" and summary.conditioner.fault is None
    assert summary.recording is None
    assert summary.extra == {"added_by_a_later_version": {"x": 1}}
    assert summary.to_dict() == {**doc, "recording": None}
    # The minimal summary a run writes when building the full one failed.
    minimal = {"experiment": "sine", "controller": "pid", "exit": "stopped: x", "run_dir": "r",
               "recording": {"status": "done"}}
    assert RunSummary.from_dict(minimal).to_dict() == minimal


def test_a_file_that_is_not_a_summary_is_one_error(tmp_path):
    path = tmp_path / "summary.json"
    for text, words in (('{"cycles": 3', "not JSON"), ("[1, 2]", "not a JSON object")):
        path.write_text(text)
        with pytest.raises(SummaryError, match=words):
            RunSummary.read(path)
    with pytest.raises(SummaryError, match="cannot read"):
        RunSummary.read(tmp_path / "missing.json")


def test_stop_fields_carry_the_outcome_into_the_summary():
    stopped = RunOutcome(StopReason(StopKind.SIGNAL, "SIGTERM received", signal.SIGTERM))
    assert stop_fields(stopped) == {"stop_reason": "SIGTERM received",
                                    "stop_kind": StopKind.SIGNAL,
                                    "stop_signal": signal.SIGTERM,
                                    "exit": "stopped: SIGTERM received"}
    assert stop_fields(RunOutcome()) == {"stop_reason": None, "stop_kind": None,
                                         "stop_signal": None, "exit": "completed"}


def test_the_recorder_writes_the_files_runfolder_names(runs):
    folder = RunFolder(runs / "sine")
    summary = RunSummary.read(folder.summary)
    assert folder.has_recording()
    info = json.loads(folder.recording.read_text())
    assert info["files"] == {"cycles": RunFolder.CYCLES, "frames_log": RunFolder.FRAMES_LOG}
    assert len(np.load(folder.cycles)) == summary.cycles
    assert folder.frames_log.stat().st_size > 0
    assert folder.config.is_file()
    assert {p.name for p in folder.path.iterdir()} <= set(RUN_FILES)
    assert not (folder.path / RunFolder.RESERVE).exists()  # released at the end


def test_the_runs_listing_reads_the_summaries_it_finds(runs, tmp_path):
    root = tmp_path / "runs"
    root.mkdir()
    for name in ("sine", "step"):
        (root / name).mkdir()
        for f in (RunFolder.SUMMARY, RunFolder.CONFIG):
            (root / name / f).write_bytes((runs / name / f).read_bytes())
    (root / "killed").mkdir()  # a recording, no summary: listed, not hidden
    np.save(RunFolder(root / "killed").cycles, np.zeros(3))
    (root / "garbled").mkdir()
    (root / "garbled" / RunFolder.SUMMARY).write_text("{")
    (root / "empty").mkdir()  # no run's files at all: not a run folder
    rows = {r.path.name: r for r in list_runs(root)}
    assert set(rows) == {"sine", "step", "killed", "garbled"}
    sine = RunSummary.read(RunFolder(root / "sine").summary)
    assert (rows["sine"].exit, rows["sine"].rig, rows["sine"].m_e_mm) == (
        "completed", "summary-sim", sine.metrics.m_e_mm)
    assert rows["sine"].misses == sine.timing.deadline_misses == 0
    assert rows["sine"].started == sine.started_at
    assert rows["step"].exit.startswith("stopped: tracking error")
    assert (rows["killed"].exit, rows["garbled"].exit) == ("no summary", "unreadable summary")
