"""Issue 14's configuration findings, one regression test each, through `rig run`.

Each was accepted (or a traceback) on a6b8b7d. Now each is one line `rig: error: <file>: <key>:
<reason>`, exit 2, before python-can constructs a bus (the `bus_spy` fixture watches python-can's
VirtualBus). What is a warning stays one, in the run's summary.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rig.cli import main
from rig.tomlschema import read_toml
from rig.trajectory import make_reference, reference_envelope
from rig.trajectory.feasibility import CHECK_WINDOW_S
from test_fuzz_toml import dump

ROOT = Path(__file__).resolve().parent.parent
SINE = ROOT / "hil" / "experiments" / "sine.toml"
PAPER_PLANT = ROOT / "src" / "rig" / "data" / "plants" / "paper.toml"


@pytest.fixture
def world(tmp_path, channel):
    """Write a sim rig and an experiment (each with `changes`) and run them in lockstep."""

    def run(capsys, rig: dict | None = None, experiment: dict | str | None = None,
            files: dict[str, str | bytes] | None = None, argv: tuple[str, ...] = ()):
        doc = read_toml(ROOT / "hil" / "rigs" / "sim.toml")
        doc["bus"]["channel"] = channel
        for table, values in (rig or {}).items():
            if isinstance(values, dict):
                doc.setdefault(table, {}).update(values)
            else:
                doc[table] = values
        (tmp_path / "rig.toml").write_text(dump(doc))
        exp = read_toml(SINE)
        if isinstance(experiment, str):
            (tmp_path / "exp.toml").write_text(experiment)
        else:
            for table, values in (experiment or {}).items():
                if isinstance(values, dict) and table != "trajectory":
                    exp.setdefault(table, {}).update(values)
                else:
                    exp[table] = values
            (tmp_path / "exp.toml").write_text(dump(exp))
        for name, content in (files or {}).items():
            path = tmp_path / name
            path.write_bytes(content) if isinstance(content, bytes) else path.write_text(content)
        code = main(["run", str(tmp_path / "exp.toml"), "--rig", str(tmp_path / "rig.toml"),
                     "--lockstep", "--duration", "0.2", "--no-record", "--no-dashboard",
                     "--out", str(tmp_path / "run"), *argv])
        return code, capsys.readouterr().err

    return run


def refused(code: int, err: str, *needles: str) -> str:
    assert "Traceback" not in err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("rig: error: ")
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("key", ["position_max_m", "position_min_m", "tracking_error_max_m",
                                 "pressure_max_pa", "saturation_max_s", "chatter_max_hz",
                                 "supply_min_pa", "sensor_frozen_s"])
@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_a_non_finite_bare_limit_is_refused(world, capsys, bus_spy, key, value):
    # position_max_m = nan turned the interlock off: a 0.2 m sine ran into both end stops.
    code, err = world(capsys, rig={"limits": {key: value}})
    refused(code, err, "rig.toml", f"limits.{key}", "finite")
    assert bus_spy == []


@pytest.mark.parametrize(("limits", "needle"), [
    ({"position_max_m": 10.0}, "limits.position_max_m"),
    ({"position_max_m": 0.2}, "stroke"),
    ({"position_min_m": -1e9}, "limits.position_min_m"),
    ({"position_min_m": -0.2}, "stroke"),
    ({"tracking_error_max_m": 0.5}, "stroke"),
    ({"feedback_missing_max": -1}, "limits.feedback_missing_max"),
    ({"feedback_missing_max": 2.5}, "whole number"),
    ({"sensor_frozen_s": 0.0}, "limits.sensor_frozen_s"),
    ({"sensor_frozen_s": 0.002}, "10 periods"),
    ({"chatter_max_hz": 1000.0}, "could never trip"),
    ({"chatter_max_hz": -1.0}, "limits.chatter_max_hz"),
    ({"chatter_max_hz": 0.0}, "limits.chatter_max_hz"),
    ({"chatter_max_hz": {"value": 50.0, "action": "off"}}, "limits.chatter_max_hz"),
    ({"supply_min_pa": {"value": 1e30}}, "limits.supply_min_pa"),
    ({"supply_min_pa": 2.0e7}, "supply"),
    ({"pressure_max_pa": 5.0e7}, "sensors' range"),
])
def test_limits_without_sense_are_refused(world, capsys, bus_spy, limits, needle):
    refused(*world(capsys, rig={"limits": limits}), "rig.toml", needle)
    assert bus_spy == []


@pytest.mark.parametrize(("rig", "needle"), [
    ({"conditioner": {"heartbeat_timeout_s": 1e9}}, "conditioner.heartbeat_timeout_s"),
    ({"conditioner": {"heartbeat_timeout_s": 0.05}}, "STATUS period"),
    ({"emulator": {"period_s": 0.01}}, "emulator.period_s: 0.01 s differs"),
    ({"emulator": {"watchdog_s": 0.001}}, "two cycles"),
    ({"emulator": {"y0": 5.0}}, "emulator.y0"),
    ({"emulator": {"y0": 0.2}}, "emulated plant's stroke"),
    ({"emulator": {"position_min_m": 0.0}}, "plausibility range must lie outside"),
    ({"emulator": {"plant_dt": 0.001, "plant": "stiff.toml"}}, "too long a step"),
    ({"bus": {"options": {"channel": "x"}}}, "bus.options.channel: set [bus] channel"),
    ({"bus": {"options": {"bitrate": 500000}}}, "bus.options.bitrate"),
    ({"bus": {"options": {"no_such_option": 1}}}, "not an option of python-can's virtual"),
    ({"bus": {"options": {"rx_queue_size": "big"}}}, "bus.options.rx_queue_size"),
    ({"bus": {"interface": "nocan"}}, "not a python-can interface"),
    ({"bus": {"options": {"can_filters": 5}}}, "bus.options.can_filters"),
    ({"bus": {"options": {"can_filters": [{"can_id": 1}]}}}, "can_filters[0]"),
    ({"bus": {"options": {"protocol": "x"}}}, "bus.options.protocol"),
    ({"name": "../../../escaped"}, "name"),
    ({"name": "x" * 300}, "name"),
    ({"calibration": {"file": "absent.toml"}}, "calibration.file"),
])
def test_profiles_without_sense_are_refused(world, capsys, bus_spy, rig, needle):
    refused(*world(capsys, rig=rig), "rig.toml", needle)
    assert bus_spy == []


@pytest.fixture(autouse=True)
def stiff_plant(tmp_path):
    """The paper's plant with a 2 kHz spool: RK4 at 1 ms cannot follow it."""
    text = PAPER_PLANT.read_text().replace("valve_bw_hz = 0.0", "valve_bw_hz = 2000.0")
    (tmp_path / "stiff.toml").write_text(text)


@pytest.mark.parametrize(("experiment", "needle"), [
    ({"observer": {"bandwidth_hz": 400.0}}, "observer.bandwidth_hz"),
    ({"trajectory": {"kind": "sine", "amplitude_m": 0.001, "frequency_hz": 300.0}},
     "trajectory.frequency_hz"),
])
def test_rates_beyond_half_the_cycle_rate_are_refused(world, capsys, bus_spy, experiment,
                                                      needle):
    rig = {"cycle": {"period_s": 0.002, "feedback_deadline_s": 0.0008,
                     "command_deadline_s": 0.0012}, "emulator": {"period_s": 0.002}}
    refused(*world(capsys, rig=rig, experiment=experiment), "exp.toml", needle)
    assert bus_spy == []


def test_a_calibration_offset_beyond_five_percent_of_the_sensor_is_refused(world, capsys,
                                                                         bus_spy):
    # position_offset_m = 0.1 drove the piston to +125 mm.
    code, err = world(capsys, rig={"calibration": {"file": "cal.toml"}},
                      files={"cal.toml": "position_offset_m = 0.1\n"})
    refused(code, err, "cal.toml", "position_offset_m", "5%")
    assert bus_spy == []


@pytest.mark.parametrize(("experiment", "needle"), [
    ("", "trajectory: missing table"),
    ('name = "../../../escaped"\n[trajectory]\nkind = "sine"\n', "name"),
    (f'name = "{"n" * 300}"\n[trajectory]\nkind = "sine"\n', "name"),
    ({"controller": {"gains": {"k1": 1e300}}}, "k1"),
    ({"trajectory": {"kind": "sine", "amplitude_m": 10.0}}, "amplitude_m"),
    ({"trajectory": {"kind": "sine", "amplitude_m": 0.2}}, "soft limits"),
    ({"trajectory": {"kind": "sine", "amplitude_m": 0.05, "offset_m": 1.0}}, "soft limits"),
    ({"trajectory": {"kind": "step", "amplitude_m": 0.5}}, "soft limits"),
])
def test_experiments_without_sense_are_refused(world, capsys, bus_spy, experiment, needle):
    # 5 s: past the sine's 0.5 s ramp-in (the check covers what the run will reach).
    refused(*world(capsys, experiment=experiment, argv=("--duration", "5")), "exp.toml", needle)
    assert bus_spy == []


DEEP = "x = " + "[" * 3000 + "]" * 3000 + "\n"
DEEP_TABLE = "x = " + "{ a = " * 3000 + "1" + " }" * 3000 + "\n"


@pytest.mark.parametrize("text", [DEEP, DEEP_TABLE, b"name = \"\xff\xfe\"\n"],
                         ids=["arrays", "inline-tables", "invalid-utf8"])
@pytest.mark.parametrize("where", ["rig", "experiment", "plant", "gains", "calibration"])
def test_unreadable_toml_is_one_line_wherever_it_is(world, capsys, bus_spy, tmp_path, text,
                                                    where):
    # Deep nesting was a RecursionError, invalid UTF-8 in a plant file a UnicodeDecodeError.
    rig, experiment, files = {}, None, {"bad.toml": text}
    if where in ("rig", "experiment"):
        files = {f"{where[:3]}.toml": text}  # written over the valid rig.toml / exp.toml
    elif where == "plant":
        rig = {"model": {"plant": "bad.toml"}}
    elif where == "gains":
        experiment = {"controller": {"gain_set": str(tmp_path / "bad.toml")}}
    else:
        rig = {"calibration": {"file": "bad.toml"}}
    line = refused(*world(capsys, rig=rig, experiment=experiment, files=files))
    assert ("bad.toml" if where not in ("rig", "experiment") else f"{where[:3]}.toml") in line
    assert bus_spy == []


def test_force_infeasibility_stays_a_warning_in_the_summary(world, capsys, tmp_path):
    # The paper's printed quasi-sine needs ~22 kN of a 4 kN cylinder: warned, and run.
    code, err = world(capsys, experiment=read_toml(ROOT / "hil" / "experiments"
                                                   / "quasi-sine.toml"))
    assert code in (0, 1), err
    assert "rig: warning: force" in err
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert any(w.startswith("force") for w in summary["warnings"])


@pytest.mark.parametrize("duration", ["1e6", "1e9", "nan", "inf"])
def test_a_duration_beyond_a_day_is_refused_at_once(capsys, bus_spy, duration):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--lockstep", "--duration", duration])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--duration" in err
    assert bus_spy == []


class Counting:
    """A reference that counts its samples (the cost of the feasibility check)."""

    def __init__(self, ref):
        self.ref, self.samples = ref, 0
        self.kind, self.quantity, self.duration_s = ref.kind, ref.quantity, ref.duration_s

    def sample(self, t):
        self.samples += 1
        return self.ref.sample(t)


@pytest.mark.parametrize("kind", ["sine", "quasi-sine", "step"])
def test_the_feasibility_check_costs_the_same_for_a_minute_and_a_day(kind):
    from rig.plant import load_plant

    plant = load_plant("paper")
    counts, envelopes = [], []
    for duration in (60.0, 86400.0):
        ref = Counting(make_reference(kind))
        envelopes.append(reference_envelope(ref, plant, duration, dt=1e-3))
        counts.append(ref.samples)
    assert abs(counts[0] - counts[1]) <= 2 and counts[1] <= 3 * (CHECK_WINDOW_S / 1e-3 + 2)
    # ... and sees the same extremes (the reference is periodic or settled by then).
    assert envelopes[1].x_max == pytest.approx(envelopes[0].x_max, rel=1e-3)
    assert envelopes[1].f_peak == pytest.approx(envelopes[0].f_peak, rel=1e-3)


RIGS = sorted((ROOT / "hil" / "rigs").glob("*.toml"))
EXPERIMENTS = sorted((ROOT / "hil" / "experiments").glob("*.toml"))


@pytest.mark.parametrize("rig_path", RIGS, ids=[p.stem for p in RIGS])
def test_every_shipped_experiment_passes_every_check_on_every_shipped_rig(rig_path, bus_spy):
    # The cross-checks are not allowed to refuse what the project ships (the bench's
    # calibration file is written on the bench by `rig calibrate`, so it is left out here).
    import dataclasses

    from rig.config import load_experiment, load_rig
    from rig.host.run import Run, RunRequest
    from rig.identify.settings import load_identify_experiment

    rig = dataclasses.replace(load_rig(rig_path), calibration_file=None)
    for path in EXPERIMENTS:
        if path.stem == "identify":  # rig identify's: its own loader, then an ordinary run
            experiment, _ = load_identify_experiment(path, rig.cycle.period_s, rig.limits.u_max_v)
        else:
            experiment = load_experiment(path)
        Run(RunRequest(rig=rig, experiment=experiment, lockstep=True, quiet=True))
    assert bus_spy == []


def test_rig_run_on_an_identification_experiment_points_at_rig_identify(capsys, bus_spy):
    code = main(["run", str(ROOT / "hil" / "experiments" / "identify.toml"), "--lockstep",
                 "--no-dashboard"])
    refused(code, capsys.readouterr().err, "identify.toml: identify", "rig identify")
    assert bus_spy == []


def test_the_bench_profile_wants_its_calibration_file(capsys, bus_spy):
    code = main(["run", str(SINE), "--rig", str(ROOT / "hil" / "rigs" / "bench.toml"),
                 "--no-dashboard"])
    refused(code, capsys.readouterr().err, "bench.toml: calibration.file",
            "bench-calibration.toml: no such file", "rig calibrate")
    assert bus_spy == []
