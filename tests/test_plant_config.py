"""Plant parameter sets as data: the shipped sets, a user's own bench file, and bad files."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from rig.plant import (
    Plant,
    PlantConfigError,
    PlantParams,
    load_plant,
    load_plant_file,
    shipped_plants,
)

PAPER_VALUES = dict(m=200.0, A=3.14e-4, B=1.2e3, K=6e3, ksv=1.2e-5, beta_e=5e8, rho=900.0,
                    Cd=0.6, Ps=1.3e7, w=0.0820, Ct=1e-12, Vt=1.388e-4, stroke=0.25,
                    coulomb=0.0, valve_bw_hz=0.0, delay_s=0.0, u_max=24.0)


def write_toml(path: Path, params: PlantParams, drop: str = "", extra: str = "") -> Path:
    lines = [] if drop == "name" else [f"name = {params.name!r}".replace("'", '"')]
    for f in dataclasses.fields(params):
        if f.name not in ("name", drop):
            lines.append(f"{f.name} = {getattr(params, f.name)!r}")
    path.write_text("\n".join([*lines, extra]) + "\n", encoding="utf-8")
    return path


def test_shipped_sets():
    assert {"paper", "bench"} <= set(shipped_plants())
    paper = load_plant("paper")
    for key, value in PAPER_VALUES.items():
        assert getattr(paper, key) == value, key
    bench = load_plant("bench")
    ratios = {k: getattr(bench, k) / getattr(paper, k) for k in ("beta_e", "B", "Ct", "m")}
    assert ratios == pytest.approx({"beta_e": 0.7, "B": 1.5, "Ct": 5.0, "m": 1.1})
    assert (bench.coulomb, bench.valve_bw_hz, bench.valve_zeta) == (100.0, 100.0, 0.7)
    assert bench.delay_s == pytest.approx(2e-4)
    assert (bench.K, bench.A, bench.Ps, bench.w, bench.ksv) == (
        paper.K, paper.A, paper.Ps, paper.w, paper.ksv)


def test_user_file_round_trips(tmp_path):
    mine = dataclasses.replace(load_plant("bench"), name="my rig", K=0.0, stroke=0.4,
                               delay_s=3.7e-4, valve_zeta=0.55)
    path = write_toml(tmp_path / "my_rig.toml", mine)
    loaded = load_plant(str(path))
    assert loaded == mine
    # and it drives a plant like any other set
    plant = Plant(loaded)
    plant.advance(1.0, 0.05)
    assert plant.y > 0.0


def test_optional_keys_take_their_defaults(tmp_path):
    text = "\n".join(f"{k} = {v!r}" for k, v in PAPER_VALUES.items()
                     if k not in ("coulomb", "valve_bw_hz", "delay_s", "u_max"))
    path = tmp_path / "short.toml"
    path.write_text('name = "short"\n' + text + "\n", encoding="utf-8")
    loaded = load_plant(str(path))
    assert loaded == dataclasses.replace(load_plant("paper"), name="short")


def test_integers_are_accepted_as_numbers(tmp_path):
    path = write_toml(tmp_path / "ints.toml", load_plant("paper"), drop="m", extra="m = 200")
    assert load_plant(str(path)).m == 200.0


@pytest.mark.parametrize(
    ("drop", "extra", "key", "reason"),
    [
        ("", "stiffnes = 3.0", "stiffnes", "unknown key"),
        ("Vt", "", "Vt", "missing key"),
        ("name", "", "name", "missing key"),
        ("beta_e", 'beta_e = "5e8"', "beta_e", "expected a number"),
        ("Ps", "Ps = true", "Ps", "expected a number"),
        ("name", "name = 3", "name", "non-empty string"),
        ("m", "m = 0.0", "m", "is outside (0, 100000] kg"),
        ("A", "A = -3.14e-4", "A", "is outside (0, 0.1] m²"),
        ("Ct", "Ct = -1e-12", "Ct", "is outside [0, 1e-06]"),
        ("rho", "rho = nan", "rho", "must be a finite number"),
        ("stroke", "stroke = inf", "stroke", "must be a finite number"),
        ("m", "m = 1e300", "m", "is outside (0, 100000] kg"),
    ],
)
def test_bad_file_names_file_and_key(tmp_path, drop, extra, key, reason):
    path = write_toml(tmp_path / "bad.toml", load_plant("paper"), drop=drop, extra=extra)
    with pytest.raises(PlantConfigError) as info:
        load_plant(str(path))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {key}: ")
    assert reason in message


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(PlantConfigError, match=r"nowhere\.toml: no such file"):
        load_plant(str(tmp_path / "nowhere.toml"))
    broken = tmp_path / "broken.toml"
    broken.write_text("m = = 3\n", encoding="utf-8")
    with pytest.raises(PlantConfigError, match=r"broken\.toml: malformed TOML") as info:
        load_plant(str(broken))
    assert "\n" not in str(info.value)
    with pytest.raises(PlantConfigError, match=r"no shipped plant.*paper"):
        load_plant("papper")


def test_params_built_in_code_are_checked_too():
    with pytest.raises(PlantConfigError, match=r"plant 'x': Vt: 0 m³ is outside"):
        dataclasses.replace(load_plant("paper"), name="x", Vt=0.0)
    with pytest.raises(PlantConfigError, match="delay_s: must be a finite number"):
        dataclasses.replace(load_plant("paper"), delay_s=math.inf)


SE = "\n[standard_error]\nbeta_e = 2.5e6\nB = 12\ndelay_s = 3e-6\n"


def test_a_standard_error_table_is_read_beside_the_values(tmp_path):
    path = write_toml(tmp_path / "se.toml", load_plant("bench"), extra=SE)
    params, errors = load_plant_file(str(path))
    assert params == load_plant(str(path)) == load_plant("bench")
    assert errors == {"beta_e": 2.5e6, "B": 12.0, "delay_s": 3e-6}
    assert load_plant_file("bench")[1] == {}


@pytest.mark.parametrize(("extra", "key", "reason"), [
    ("\n[standard_error]\nstiffnes = 1.0\n", "standard_error.stiffnes", "unknown key"),
    ("\n[standard_error]\nname = 1.0\n", "standard_error.name", "unknown key"),
    ("\n[standard_error]\nbeta_e = -1.0\n", "standard_error.beta_e", "is outside [0, 1e+10]"),
    ("\n[standard_error]\nm = nan\n", "standard_error.m", "must be a finite number"),
    ("\n[standard_error]\nB = inf\n", "standard_error.B", "must be a finite number"),
    ('\n[standard_error]\nK = "3"\n', "standard_error.K", "expected a number"),
    ("\nstandard_error = 3.0\n", "standard_error", "expected a table"),
])
def test_a_bad_standard_error_names_file_and_key(tmp_path, extra, key, reason):
    path = write_toml(tmp_path / "bad-se.toml", load_plant("bench"), extra=extra)
    with pytest.raises(PlantConfigError) as info:
        load_plant(str(path))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {key}: ")
    assert reason in message
