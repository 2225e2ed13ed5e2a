"""`rig calibrate`: offsets measured at rest, written with a backup, applied by the next run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rig.bench.calibrate import CalibrationError, measure, write
from rig.config import parse_experiment
from rig.host.calibration import Calibration, load_calibration, save_calibration
from rig.host.run import Run, RunRequest
from test_bench_support import rig_toml, run_cli, sim_rig

Y0 = 0.005  # where the emulated piston rests: 5 mm off the transducer's zero


def cal_rig(channel, tmp_path, **emulator):
    return sim_rig(channel, emulator={"y0": Y0, **emulator},
                   calibration={"file": "cal.toml"}, source=tmp_path / "rig.toml")


def first_cycles(rig, out):
    """What a short recorded run sees in its first 20 enabled cycles (before anything moves)."""
    exp = parse_experiment({"name": "hold", "duration_s": 0.3,
                            "trajectory": {"kind": "sine", "amplitude_m": 0.0}},
                           "<test experiment>")
    Run(RunRequest(rig=rig, experiment=exp, lockstep=True, out_dir=out, quiet=True)).execute()
    return np.load(out / "cycles.npy")[:20]


def test_offsets_are_written_with_a_backup_and_shift_what_the_run_sees(channel, tmp_path):
    rig = cal_rig(channel, tmp_path)
    path = tmp_path / "cal.toml"
    assert rig.calibration_file == path
    save_calibration(path, Calibration(0.0, 0.0, 0.0))  # a named file must exist to run
    before = first_cycles(rig, tmp_path / "before")
    assert np.mean(before["y"]) == pytest.approx(Y0, abs=2e-5)  # uncalibrated: raw 5 mm
    save_calibration(path, Calibration(0.0, 123.0, 456.0))
    first = path.read_text()

    result = measure(rig, seconds=0.3, at_m=0.0, lockstep=True)
    assert result.old.position_offset_m == 0.0
    assert result.new.position_offset_m == pytest.approx(Y0, abs=2e-6)  # mean of 300 samples
    # Without --pressures the pressure offsets are kept.
    assert (result.new.pressure_a_offset_pa, result.new.pressure_b_offset_pa) == (123.0, 456.0)
    backup = write(result)
    assert backup == tmp_path / "cal.toml.bak" and backup.read_text() == first
    persisted = load_calibration(path)
    assert persisted.position_offset_m == result.new.position_offset_m

    after = first_cycles(rig, tmp_path / "after")
    assert np.mean(after["y"]) == pytest.approx(0.0, abs=2e-5)  # the cycle subtracts it first
    assert after["xd"][0] == pytest.approx(0.0, abs=2e-5)  # and the reference starts there
    assert np.mean(after["pA"]) == pytest.approx(np.mean(before["pA"]) - 123.0, abs=2e3)


def test_at_mm_names_where_the_piston_is(channel, tmp_path):
    result = measure(cal_rig(channel, tmp_path), seconds=0.2, at_m=0.004, lockstep=True)
    assert result.new.position_offset_m == pytest.approx(Y0 - 0.004, abs=2e-6)


def test_pressures_are_zeroed_only_when_depressurised(channel, tmp_path):
    with pytest.raises(CalibrationError, match="switch the pump off"):
        measure(cal_rig(channel, tmp_path), seconds=0.2, pressures=True, lockstep=True)
    vented = cal_rig(channel + "-vented", tmp_path, faults=[{"kind": "supply_loss"}])
    result = measure(vented, seconds=0.5, pressures=True, lockstep=True)
    assert result.new.pressure_a_offset_pa == pytest.approx(result.means[1])
    assert result.new.pressure_b_offset_pa == pytest.approx(result.means[2])
    assert 0.0 <= result.means[1] < 5e3 and 0.0 <= result.means[2] < 5e3


def test_a_profile_without_calibration_file_is_refused(channel):
    with pytest.raises(CalibrationError, match=r"names no calibration file.*--calibration FILE"):
        measure(sim_rig(channel), seconds=0.1, lockstep=True)


def test_cli_writes_with_yes_and_not_without(channel, tmp_path, capsys):
    path = rig_toml(tmp_path / "rig.toml", channel,
                    f'y0 = {Y0}\n[calibration]\nfile = "cal.toml"\n')
    assert run_cli(["calibrate", "--rig", str(path), "--seconds", "0.2"]) == 1
    assert not (tmp_path / "cal.toml").exists()
    assert "not written" in capsys.readouterr().err
    assert run_cli(["calibrate", "--rig", str(path), "--seconds", "0.2", "--yes"]) == 0
    out = capsys.readouterr().out
    assert "position (mm)" in out and "(kept)" in out
    assert load_calibration(tmp_path / "cal.toml").position_offset_m == pytest.approx(
        Y0, abs=1e-5)


def test_calibration_is_rehearsed_on_the_shipped_sim_rig_in_the_users_folder(tmp_path,
                                                                               capsys,
                                                                               monkeypatch):
    # The embedded sim profile lives in the installed package: --calibration puts the file
    # in the operator's folder, and the same flag makes run use it.
    monkeypatch.chdir(tmp_path)
    assert run_cli(["calibrate", "--calibration", "mine.toml", "--at-mm", "2", "--yes",
                    "--seconds", "0.2"]) == 0
    written = load_calibration(tmp_path / "mine.toml")
    assert written.position_offset_m == pytest.approx(-0.002, abs=2e-5)  # it is at 0, says 2
    capsys.readouterr()
    assert run_cli(["run", "--lockstep", "--no-dashboard", "--quiet", "--duration", "0.3",
                    "--calibration", "mine.toml", "--out", "run"]) == 0
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["rig"]["calibration_file"] == str(tmp_path / "mine.toml")  # where it was
    assert run_cli(["run", "--lockstep", "--no-dashboard", "--calibration", "none.toml"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.toml: no such file" in err[0]
