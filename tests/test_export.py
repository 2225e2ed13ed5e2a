"""rig export and rig runs on a real (short, lockstep) run folder, each file read back by the
other library: asammdf and python-can's MF4Reader for MF4, python-can's readers for BLF/ASC,
numpy for CSV."""

from __future__ import annotations

import json

import can
import numpy as np
import pytest

from rig.cli import main
from rig.record.layout import CYCLE_NAMES, CYCLE_UNITS

asammdf = pytest.importorskip("asammdf", reason="the [export] extra (asammdf) is not installed")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "run"
    code = main(["run", "--lockstep", "--no-dashboard", "--quiet", "--duration", "0.5",
                 "--out", str(out)])
    assert code == 0
    return out


def _frames(path):
    return [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data), m.is_rx)
            for m in can.LogReader(path)]


def test_every_cycle_channel_has_a_unit_and_a_description():
    assert set(CYCLE_UNITS) == set(CYCLE_NAMES)
    assert all(text for _, text in CYCLE_UNITS.values())


def test_mf4_holds_every_cycle_channel_with_its_unit_and_the_raw_frames(run_dir, tmp_path,
                                                                         capsys):
    out = tmp_path / "run.mf4"
    assert main(["export", str(run_dir), "--format", "mf4", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    cycles = np.load(run_dir / "cycles.npy")
    with asammdf.MDF(out) as mdf:
        for name in CYCLE_NAMES:
            if name == "t":
                continue
            signal = mdf.get(name)
            assert signal.unit == CYCLE_UNITS[name][0], name
            assert signal.comment == CYCLE_UNITS[name][1], name
            np.testing.assert_array_equal(signal.samples, cycles[name], err_msg=name)
            np.testing.assert_array_equal(signal.timestamps, cycles["t"])
    logged = _frames(run_dir / "frames.log")
    read = [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data), m.is_rx)
            for m in can.MF4Reader(out)]
    assert len(logged) > 1000
    assert sorted(read) == sorted(logged)


@pytest.mark.parametrize("fmt, reader", [("blf", can.BLFReader), ("asc", can.ASCReader)])
def test_blf_and_asc_hold_every_frame(run_dir, tmp_path, fmt, reader):
    out = tmp_path / f"run.{fmt}"
    assert main(["export", str(run_dir), "--format", fmt, "--out", str(out)]) == 0
    logged = _frames(run_dir / "frames.log")
    read = [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data), m.is_rx)
            for m in reader(out)]
    assert [f[1:] for f in read] == [f[1:] for f in logged]
    # ASC keeps times relative to its first frame, BLF absolute: compare the intervals
    t_read, t_logged = (np.array([f[0] for f in frames]) for frames in (read, logged))
    assert np.allclose(t_read - t_read[0], t_logged - t_logged[0], atol=2e-6)


def test_csv_has_a_unit_in_each_header_and_the_recorded_values(run_dir):
    assert main(["export", str(run_dir), "--format", "csv"]) == 0
    path = run_dir / f"{run_dir.name}.csv"
    header = path.read_text(encoding="utf-8").splitlines()[0].split(",")
    assert "y [m]" in header and "pA [Pa]" in header and "seq" in header
    values = np.loadtxt(path, delimiter=",", skiprows=1)
    cycles = np.load(run_dir / "cycles.npy")
    np.testing.assert_array_equal(values[:, header.index("y [m]")], cycles["y"])


@pytest.mark.parametrize("args, needle", [
    (["export", "{missing}", "--format", "mf4"], "not a run folder"),
    (["export", "{empty}", "--format", "blf"], "frames.log: no such file"),
    (["export", "{empty}", "--format", "csv"], "cycles.npy: no such file"),
])
def test_bad_folders_are_one_line(tmp_path, capsys, args, needle):
    (tmp_path / "empty").mkdir()
    argv = [a.format(missing=tmp_path / "missing", empty=tmp_path / "empty") for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and err[0].startswith("rig: error:")


def test_runs_lists_newest_first_and_shows_a_run_without_summary(tmp_path, capsys,
                                                                  monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    for name, started, m_e in (("old", "2026-01-01T10:00:00+00:00", 0.5),
                               ("new", "2026-02-01T10:00:00+00:00", 0.25)):
        folder = tmp_path / name
        folder.mkdir()
        summary = {"started": started, "experiment": name, "controller": "pid", "exit":
                   "completed", "metrics": {"M_e_mm": m_e}, "timing": {"deadline_misses": 3}}
        (folder / "summary.json").write_text(json.dumps(summary))
    (tmp_path / "killed").mkdir()
    (tmp_path / "killed" / "frames.log").write_text("")
    (tmp_path / "not-a-run").mkdir()
    assert main(["runs", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.index("new") < out.index("old")
    assert "no summary" in out and "not-a-run" not in out
    assert "0.250" in out and "0.500" in out


def test_runs_on_a_missing_folder_is_one_line(tmp_path, capsys):
    assert main(["runs", str(tmp_path / "nope")]) == 2
    assert "no such folder" in capsys.readouterr().err


def test_record_blf_writes_the_raw_frames_as_blf_during_the_run(tmp_path):
    from rig.config import embedded_rig_path

    rig = tmp_path / "rig.toml"
    rig.write_text(embedded_rig_path().read_text(encoding="utf-8")
                   + "\n[record]\nblf = true\n")
    out = tmp_path / "run"
    assert main(["run", "--rig", str(rig), "--lockstep", "--no-dashboard", "--quiet",
                 "--duration", "0.3", "--out", str(out)]) == 0
    recording = json.loads((out / "recording.json").read_text())
    assert recording["files"]["frames_blf"] == "frames.blf"
    blf = [(m.arbitration_id, bytes(m.data), m.is_rx) for m in can.BLFReader(out / "frames.blf")]
    assert len(blf) > 500
    assert blf == [f[1:] for f in _frames(out / "frames.log")]


def test_record_blf_must_be_true_or_false(tmp_path, capsys):
    from rig.config import embedded_rig_path

    rig = tmp_path / "rig.toml"
    rig.write_text(embedded_rig_path().read_text(encoding="utf-8") + "\n[record]\nblf = 1\n")
    assert main(["run", "--rig", str(rig), "--lockstep", "--no-dashboard"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "record.blf" in err[0]
