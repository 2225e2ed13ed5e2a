"""What a run leaves on disk: every cycle recorded, raw frames that re-decode, kill-safe files."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from rig.config import parse_experiment, parse_rig
from rig.host.run import Run, RunRequest
from rig.protocol import default_dbc_path


def sim(channel: str):
    return parse_rig({"name": "rec", "bus": {"interface": "virtual", "channel": channel},
                      "emulator": {"plant": "bench", "seed": 5}}, "<rec rig>")


def commands(log: Path) -> list[dict]:
    db = cantools.database.load_file(str(default_dbc_path()))
    cmd = db.get_message_by_name("COMMAND")
    with can.LogReader(str(log)) as reader:
        return [cmd.decode(m.data) for m in reader if m.arbitration_id == cmd.frame_id]


def test_a_60_s_lockstep_run_is_recorded_cycle_for_cycle(tmp_path, channel):
    exp = parse_experiment({"name": "sine", "duration_s": 60.0}, "<60 s>")
    run = Run(RunRequest(rig=sim(channel), experiment=exp, lockstep=True,
                         out_dir=tmp_path / "run", record=True, quiet=True))
    summary = run.execute()
    assert summary["exit"] == "completed" and summary["cycles"] == 60_000
    rec = summary["recording"]
    assert rec["cycles_recorded"] == 60_000 and rec["lost_records"] == 0
    cycles = np.load(tmp_path / "run" / "cycles.npy")
    assert len(cycles) == 60_000
    assert (np.diff(cycles["seq"]) == 1).all()
    # The host's own trace (its last block; the blocks before were folded into the metrics)
    # holds the same values as the recorded cycles.
    n, first = run.trace.n, run.trace.folded
    assert n > 0 and first + n == 60_000
    for field, column in (("t", "t"), ("xd", "xd"), ("y", "y"), ("u", "u")):
        trace = np.frombuffer(getattr(run.trace, field), count=n)
        assert np.array_equal(cycles[column][first:], trace), field

    # The raw log re-decodes with cantools to the same command voltages, in order, to within
    # the DBC's D/A resolution (the record holds the controller's float, the frame its code).
    sent = commands(tmp_path / "run" / "frames.log")
    enabled = [c["ValveVoltage"] for c in sent if c["Enable"] == 1]
    assert len(enabled) == 60_000
    step = 0.00075
    assert np.allclose(enabled, cycles["u"], atol=step / 2 + 1e-12)
    assert all(c["ValveVoltage"] == 0 and c["Enable"] == 0 for c in sent[-3:])


def test_sigkill_of_the_host_leaves_readable_files(tmp_path, channel):
    out = tmp_path / "run"
    rig = tmp_path / "rig.toml"
    rig.write_text(f'name = "k"\n[bus]\ninterface = "virtual"\nchannel = "{channel}"\n'
                   '[emulator]\nplant = "bench"\n')
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "run", "--rig", str(rig), "--lockstep",
         "--duration", "600", "--no-dashboard", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        info = out / "recording.json"
        deadline = time.monotonic() + 60
        # Wait until the recorder has flushed a few chunks: more than the 1000 cycles asserted
        # below (203 bytes each; at 200 kB a kill could land just before the 1000th).
        while time.monotonic() < deadline:
            if (out / "cycles.npy").exists() and (out / "cycles.npy").stat().st_size > 300_000:
                break
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        # The recorder notices its host is gone, drains what was published and closes.
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                doc = json.loads(info.read_text())
            except (OSError, ValueError):
                doc = {}
            if doc.get("end") == "host_lost":
                break
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists()  # the host died before it could write one
    assert doc.get("end") == "host_lost"
    cycles = np.load(out / "cycles.npy")
    assert len(cycles) == doc["cycles_recorded"] > 1000
    assert (np.diff(cycles["seq"]) == 1).all()
    assert np.isfinite(cycles["y"]).all()
    sent = commands(out / "frames.log")
    enabled = [c for c in sent if c["Enable"] == 1]
    # Every enabled cycle recorded has its command in the raw log, and nothing was lost
    # beyond what the host had published when it died.
    assert len(enabled) >= len(cycles)
    assert doc["lost_records"] == 0


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
def test_the_raw_log_is_in_time_order(tmp_path, channel, lockstep):
    """Received frames keep their arrival stamps, and a frame that waited in the receive queue
    while the host sent (the conditioner's AUX and STATUS) is published after lines stamped
    later than itself; the log is written in time order all the same."""
    exp = parse_experiment({"name": "sine", "duration_s": 2.0}, "<2 s>")
    run = Run(RunRequest(rig=sim(channel), experiment=exp, lockstep=lockstep,
                         out_dir=tmp_path / "run", record=True, quiet=True))
    summary = run.execute()
    rec = summary["recording"]
    with can.LogReader(tmp_path / "run" / "frames.log") as reader:
        logged = list(reader)
    stamps = [m.timestamp for m in logged]
    assert len(logged) == rec["frames_recorded"] == summary["bus_counters"]["tx_frames"] + (
        summary["bus_counters"]["rx_frames"])
    assert rec["frames_late"] == 0
    assert all(b >= a for a, b in itertools.pairwise(stamps))
    assert any(m.is_rx for m in logged) and any(not m.is_rx for m in logged)
