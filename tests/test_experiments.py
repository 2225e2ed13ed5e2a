"""What `rig run EXPERIMENT` finds: the shipped experiments by name, the default sine."""

from __future__ import annotations

import pathlib
import re
from importlib import resources

import pytest

from rig.cli import main
from rig.config import load_experiment
from rig.control.gains import resolve_gains
from rig.errors import ConfigError
from rig.experiments import resolve_experiment, shipped_experiments

HIL = pathlib.Path(__file__).resolve().parents[1] / "hil" / "experiments"


def test_the_clone_and_the_package_ship_the_same_experiments():
    assert shipped_experiments() == sorted(p.stem for p in HIL.glob("*.toml"))
    assert {"sine", "step", "el-centro"} <= set(shipped_experiments())


def test_no_argument_is_exactly_the_shipped_sine():
    default = load_experiment(resolve_experiment(None))
    shipped = load_experiment(HIL / "sine.toml")
    for field in ("name", "duration_s", "controller", "gain_set", "gains", "trajectory",
                  "observer", "observer_bandwidth_hz", "metrics_start_s", "disturbance"):
        assert getattr(default, field) == getattr(shipped, field), field
    assert default.metrics_start_s > 0  # scored after the ramp, as the file says


@pytest.mark.parametrize("name", ["step", "el-centro", "quasi-sine-1hz"])
def test_a_bare_name_finds_the_shipped_experiment(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # from anywhere, not only a clone's root
    assert resolve_experiment(name).read_bytes() == (HIL / f"{name}.toml").read_bytes()


def test_a_file_in_the_working_directory_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "step").write_text('name = "mine"\n')
    assert resolve_experiment("step") == pathlib.Path("step")


@pytest.mark.parametrize("argument, reason", [("sinx", "not a shipped experiment"),
                                              ("nope/sine.toml", "no such file")])
def test_an_unknown_experiment_names_the_shipped_ones(argument, reason):
    with pytest.raises(ConfigError, match=reason) as info:
        resolve_experiment(argument)
    assert "hil/experiments" in str(info.value) and "sine, sine-disturbance" in str(info.value)


def test_rig_run_with_an_unknown_name_is_one_line_and_exit_2(capsys):
    assert main(["run", "sinx", "--lockstep", "--no-dashboard"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rig: error: sinx:")


def test_a_gain_set_path_in_an_experiment_is_relative_to_the_experiment(tmp_path, monkeypatch):
    # From any working folder the file means the same gains: a relative path read from the
    # working folder found another gains.toml there, or none.
    folder = tmp_path / "bench"
    folder.mkdir()
    shipped = (resources.files("rig") / "data" / "gains" / "bench.toml").read_text("utf-8")
    (folder / "gains.toml").write_text(re.sub(r"(?m)^c1 = .*$", "c1 = 80.0", shipped))
    (folder / "sine.toml").write_text('[controller]\nname = "absmc"\ngain_set = "gains.toml"\n'
                                      '[trajectory]\nkind = "sine"\n')
    (tmp_path / "gains.toml").write_text(shipped)  # the decoy in the working folder
    monkeypatch.chdir(tmp_path)
    experiment = load_experiment(folder / "sine.toml")
    assert pathlib.Path(experiment.gain_set) == folder / "gains.toml"
    assert resolve_gains("absmc", experiment.gain_set)["c1"] == 80.0
    absolute = tmp_path / "gains.toml"
    (folder / "abs.toml").write_text(f'[controller]\ngain_set = "{absolute}"\n'
                                     '[trajectory]\nkind = "sine"\n')
    assert load_experiment(folder / "abs.toml").gain_set == str(absolute)
    monkeypatch.setenv("HOME", str(folder))  # ~ is the user's, from any file
    (folder / "home.toml").write_text('[controller]\ngain_set = "~/gains.toml"\n'
                                      '[trajectory]\nkind = "sine"\n')
    assert load_experiment(folder / "home.toml").gain_set == str(folder / "gains.toml")


def test_an_identify_prior_path_is_relative_to_the_experiment(tmp_path, monkeypatch):
    # The same rule for [identify] prior as for gain_set: the experiment file's folder.
    from rig.identify.settings import default_experiment_path, load_identify_experiment
    from rig.plant import load_plant

    folder = tmp_path / "bench"
    folder.mkdir()
    shipped = (resources.files("rig") / "data" / "plants" / "bench.toml").read_text("utf-8")
    (folder / "prior.toml").write_text(re.sub(r"(?m)^m = .*$", "m = 123.0", shipped))
    text = default_experiment_path().read_text("utf-8")
    (folder / "ident.toml").write_text(text.replace("[identify]\n", '[identify]\nprior = '
                                                    '"prior.toml"\n', 1))
    monkeypatch.chdir(tmp_path)
    _, settings = load_identify_experiment(folder / "ident.toml", 1e-3, 24.0)
    assert pathlib.Path(settings.prior) == folder / "prior.toml"
    assert load_plant(settings.prior).m == 123.0
    # the loader's own rule tells a path from a shipped name: a separator is enough
    (folder / "plants").mkdir()
    (folder / "plants" / "p").write_text(re.sub(r"(?m)^m = .*$", "m = 124.0", shipped))
    (folder / "ident2.toml").write_text(text.replace("[identify]\n", '[identify]\nprior = '
                                                     '"plants/p"\n', 1))
    _, settings = load_identify_experiment(folder / "ident2.toml", 1e-3, 24.0)
    assert load_plant(settings.prior).m == 124.0
