"""Run folders are never overwritten and default names stay in runs/ (issue 14, deliverable 5)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from datetime import datetime, timedelta
from pathlib import Path

import can
import pytest

from rig.cli import main
from rig.host import rundir
from rig.margins.probe import plant_toml

RIG = """
name = "folders"
[bus]
interface = "virtual"
channel = "{channel}"
[emulator]
plant = "bench"
"""
QUICK = ("--lockstep", "--no-dashboard", "--quiet", "--duration", "0.3")


@pytest.fixture
def rig_file(tmp_path, channel) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(RIG.format(channel=channel))
    return path


def _run(capsys, *argv: str) -> tuple[int, list[str]]:
    code = main(["run", *argv])
    return code, capsys.readouterr().err.strip().splitlines()


def _silent_bus(channel: str):
    """A listener on the rig's channel: what it receives, the run sent."""
    return can.Bus(interface="virtual", channel=channel)


@pytest.mark.parametrize("shape", ["file", "under a file", "dangling link"])
def test_out_that_cannot_be_a_folder_is_one_line_before_the_bus(tmp_path, capsys, rig_file,
                                                                channel, shape):
    target = tmp_path / "x"
    if shape == "file":
        target.write_text("not a folder")
        out = target
    elif shape == "under a file":
        target.write_text("not a folder")
        out = target / "run"
    else:
        target.symlink_to(tmp_path / "nowhere")
        out = target
    listener = _silent_bus(channel)
    try:
        code, lines = _run(capsys, "--rig", str(rig_file), *QUICK, "--out", str(out))
        assert listener.recv(timeout=0.2) is None
    finally:
        listener.shutdown()
    assert code == 2
    assert len(lines) == 1 and lines[0].startswith(f"rig: error: --out {out}"), lines


def test_missing_parents_are_created(tmp_path, capsys, rig_file):
    out = tmp_path / "a" / "b" / "run"
    code, lines = _run(capsys, "--rig", str(rig_file), *QUICK, "--no-record", "--out", str(out))
    assert code == 0, lines
    assert json.loads((out / "summary.json").read_text())["exit"] == "completed"


def test_existing_run_folder_is_refused_unless_overwrite(tmp_path, capsys, rig_file, channel):
    out = tmp_path / "run"
    assert _run(capsys, "--rig", str(rig_file), *QUICK, "--out", str(out))[0] == 0
    first = (out / "summary.json").read_text()
    (out / "notes.txt").write_text("the operator's own file")
    listener = _silent_bus(channel)
    try:
        code, lines = _run(capsys, "--rig", str(rig_file), *QUICK, "--out", str(out))
        assert listener.recv(timeout=0.2) is None  # refused before the bus opened
    finally:
        listener.shutdown()
    assert code == 2
    assert len(lines) == 1 and "not empty" in lines[0] and "--overwrite" in lines[0]
    assert (out / "summary.json").read_text() == first

    code, lines = _run(capsys, "--rig", str(rig_file), *QUICK, "--no-record", "--out", str(out),
                       "--overwrite")
    assert code == 0, lines
    assert (out / "summary.json").read_text() != first
    # The previous run's recording is gone (this run recorded nothing); the operator's file not.
    assert not (out / "cycles.npy").exists() and not (out / "frames.log").exists()
    assert (out / "notes.txt").read_text() == "the operator's own file"


def _identity(path: Path) -> tuple[int, int]:
    stat = path.stat()
    return stat.st_ino, stat.st_mtime_ns


def test_sigkilled_rerun_with_overwrite_never_shows_the_old_summary(tmp_path, rig_file):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "rig.cli", "run", "--rig", str(rig_file), "--lockstep",
           "--no-dashboard", "--quiet", "--out", str(out)]
    done = subprocess.run([*cmd, "--duration", "0.3"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads((out / "summary.json").read_text())["exit"] == "completed"
    # The old file's identity: its inode alone is not, the file system may give the new
    # cycles.npy the inode the removed one had.
    old_cycles = _identity(out / "cycles.npy")
    proc = subprocess.Popen([*cmd, "--duration", "60", "--overwrite"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            path = out / "cycles.npy"
            if path.exists() and _identity(path) != old_cycles and path.stat().st_size:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert _identity(out / "cycles.npy") != old_cycles
    assert not (out / "summary.json").exists()
    assert not (out / "config.json").exists()


# An experiment names at least its reference (a small sine: inside every soft limit).
TRAJECTORY = '[trajectory]\nkind = "sine"\namplitude_m = 0.01\nfrequency_hz = 1.0\n'


@pytest.mark.parametrize("name", ["../../../escaped", "a/b/../../c", "x" * 300,
                                  "nul\\u0000char", ".hidden", "tab\\tand space", "/abs"])
def test_default_folder_names_are_sanitised_and_stay_in_runs(tmp_path, capsys, rig_file,
                                                             monkeypatch, name):
    work = tmp_path / "deep" / "er" / "work"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    exp = work / "exp.toml"
    exp.write_text(f'name = "{name}"\nduration_s = 0.3\n{TRAJECTORY}')
    code, lines = _run(capsys, str(exp), "--rig", str(rig_file), "--lockstep", "--no-dashboard",
                       "--no-record")
    made = [p for p in tmp_path.rglob("*") if p.is_dir()]
    outside = [p for p in made if not (p == work / "runs" or (work / "runs") in p.parents
                                       or p in (tmp_path / "deep", tmp_path / "deep" / "er",
                                                work))]
    assert outside == []
    if code == 2:  # refused by the configuration's own checks: one line, nothing created
        assert len(lines) == 1 and str(exp) in lines[0]
        return
    assert code == 0, lines
    (folder,) = (work / "runs").iterdir()
    assert len(folder.name) <= 100 and not folder.name.startswith(".")
    assert set(folder.name) <= set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"
                                   "0123456789._+-")
    assert (folder / "summary.json").exists()


def test_two_runs_in_the_same_second_get_two_folders(tmp_path, capsys, rig_file, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exp = tmp_path / "exp.toml"
    exp.write_text('name = "twins"\nduration_s = 0.3\n' + TRAJECTORY)
    # The folders this second (and the next ones) would get are taken already.
    now = datetime.now()
    taken = []
    for s in range(4):
        stamp = (now + timedelta(seconds=s)).strftime("%Y%m%d-%H%M%S")
        folder = tmp_path / "runs" / f"{stamp}-twins-pid"
        folder.mkdir(parents=True)
        (folder / "summary.json").write_text('{"exit": "completed", "mine": true}')
        taken.append(folder)
    code, lines = _run(capsys, str(exp), "--rig", str(rig_file), "--controller", "pid",
                       "--lockstep", "--no-dashboard", "--no-record", "--quiet")
    assert code == 0, lines
    for folder in taken:
        assert json.loads((folder / "summary.json").read_text()) == {"exit": "completed",
                                                                     "mine": True}
    new = [p for p in (tmp_path / "runs").iterdir() if p not in taken]
    assert len(new) == 1 and new[0].name.endswith("-twins-pid-2")
    assert json.loads((new[0] / "summary.json").read_text())["experiment"] == "twins"


def test_claimed_default_folders_never_collide(tmp_path):
    candidate = rundir.default_run_dir("same", root=tmp_path / "runs")
    claimed = [rundir.claim_default(candidate) for _ in range(5)]
    assert len(set(claimed)) == 5
    assert all(p.is_dir() and p.parent == tmp_path / "runs" for p in claimed)


def test_compare_out_is_refused_when_not_empty(tmp_path, capsys):
    out = tmp_path / "study"
    out.mkdir()
    (out / "compare.json").write_text("{}")
    code = main(["compare", "--out", str(out), "--quick"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "--overwrite" in lines[0], lines
    assert (out / "compare.json").read_text() == "{}"
    assert not (out / "runs").exists()


def test_overwrite_removes_only_the_files_a_run_folder_owns(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    for name in rundir.RUN_FILES:
        (folder / name).write_text("old")
    (folder / "mine.csv").write_text("keep")
    (folder / "sub").mkdir()
    with pytest.raises(rundir.RunDirError, match="not empty"):
        rundir.prepare(folder, overwrite=False)
    rundir.prepare(folder, overwrite=True)
    assert sorted(os.listdir(folder)) == ["mine.csv", "sub"]


def test_config_json_says_where_every_file_was_whatever_the_working_folder(
        tmp_path, capsys, channel, monkeypatch):
    """A profile in its own folder names its plants relatively and is given relatively: the
    run reads them from the profile's folder, and config.json records each as an absolute
    path, so the run folder means the same read from anywhere (it recorded 'plant.toml' and
    'bench/rig.toml' as given)."""
    from rig.plant import load_plant

    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "plant.toml").write_text(plant_toml(load_plant("bench")))
    (bench / "rig.toml").write_text(
        f'name = "relative"\n[bus]\ninterface = "virtual"\nchannel = "{channel}"\n'
        '[model]\nplant = "plant.toml"\n[emulator]\nplant = "plant.toml"\nseed = 1\n')
    (bench / "exp.toml").write_text('name = "rel"\nduration_s = 0.3\n' + TRAJECTORY)
    monkeypatch.chdir(tmp_path)
    code, lines = _run(capsys, "bench/exp.toml", "--rig", "bench/rig.toml", "--lockstep",
                       "--no-dashboard", "--no-record", "--quiet", "--out", "out")
    assert code == 0, lines
    config = json.loads((tmp_path / "out" / "config.json").read_text())
    for recorded in (config["rig"]["source"], config["experiment"]["source"],
                     config["rig"]["model_plant"], config["rig"]["emulator"]["plant"]):
        assert Path(recorded).is_absolute() and Path(recorded).parent == bench, recorded
        assert Path(recorded).exists()


def test_a_bare_word_for_the_emulators_plant_is_a_shipped_name(tmp_path, capsys, channel):
    """One rule for every plant a file names (plant_reference): a word is a shipped set's name, so a
    typo is told as one, with the names there are, in one line before the bus."""
    (tmp_path / "rig.toml").write_text(
        f'name = "typo"\n[bus]\ninterface = "virtual"\nchannel = "{channel}"\n'
        '[emulator]\nplant = "bnech"\n')
    exp = tmp_path / "exp.toml"
    exp.write_text('name = "t"\nduration_s = 0.3\n' + TRAJECTORY)
    with _silent_bus(channel) as listener:
        code, lines = _run(capsys, str(exp), "--rig", str(tmp_path / "rig.toml"), "--lockstep",
                           "--no-dashboard", "--no-record")
        assert listener.recv(timeout=0.1) is None
    assert code == 2 and len(lines) == 1, lines
    assert "emulator.plant" in lines[0] and "bnech" in lines[0]
    assert "known: bench, paper" in lines[0]
