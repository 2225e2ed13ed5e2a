"""Controller units: gain sets, the shared interface, saturation, anti-windup, projection, b0,
and the observer's design."""

import dataclasses
import math

import numpy as np
import pytest

from rig.control import (
    CONTROLLERS,
    GAIN_SPECS,
    ControlConfigError,
    Controller,
    ModelTerms,
    Observer,
    StateEstimator,
    load_gain_set,
    make_controller,
)
from rig.control.base import FRICTION_ZONE
from rig.errors import RigError
from rig.plant import load_plant

PAPER = load_plant("paper")


@pytest.mark.parametrize("gain_set", ["paper", "bench", "tuned"])
def test_shipped_gain_sets_are_complete(gain_set):
    table = load_gain_set(gain_set)
    assert set(table) == set(CONTROLLERS)
    for name in CONTROLLERS:
        assert set(table[name]) == set(GAIN_SPECS[name])


def test_paper_gain_set_holds_the_papers_values():
    g = load_gain_set("paper")
    assert (g["absmc"]["h"], g["absmc"]["c1"], g["absmc"]["c2"]) == (200.0, 300.0, 400.0)
    assert (g["absmc"]["k1"], g["absmc"]["k2"], g["absmc"]["gamma"]) == (80.0, 60.0, 0.1)
    assert g["absmc"]["beta"] == 0.8
    assert (g["smc"]["k_z1"], g["smc"]["k_z3"], g["smc"]["k_sw"]) == (3000.0, 1000.0, 160.0)
    assert (g["pid"]["kp"], g["pid"]["ki"], g["pid"]["kd"]) == (40.0, 1.0, 0.2)


def test_bench_gains_are_the_paper_poles_scaled():
    p, b = load_gain_set("paper")["absmc"], load_gain_set("bench")["absmc"]
    lam = b["c1"] / p["c1"]
    assert 0.2 <= lam <= 0.3
    for key in ("c2", "k2", "h"):
        assert b[key] == pytest.approx(lam * p[key])
    assert b["k1"] == pytest.approx(lam**2 * p["k1"])
    assert 1e3 <= b["gamma"] <= 1e4


@pytest.mark.parametrize("name", CONTROLLERS)
def test_every_controller_meets_the_interface(name):
    c = make_controller(name, PAPER, gain_set="paper")
    assert isinstance(c, Controller) and c.name == name
    u = c.step(0.0, 0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 0.0, 1e-3)
    assert type(u) is float and -24.0 <= u <= 24.0
    for attr in ("u_raw", "sigma", "F_hat"):
        assert type(getattr(c, attr)) is float
    assert c.saturated is False
    # A large error saturates every controller, at exactly ±u_max, and says so.
    u = c.step(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1e-3)
    assert u == 24.0 and c.saturated and c.u_raw > 24.0
    u = c.step(0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1e-3)
    assert u == -24.0 and c.saturated and c.u_raw < -24.0


def test_overrides_apply_and_unknown_gains_are_named():
    c = make_controller("absmc", PAPER, {"gamma": 2000}, gain_set="paper")
    assert c.gamma == 2000.0
    with pytest.raises(ControlConfigError, match="gama") as info:
        make_controller("absmc", PAPER, {"gama": 2000})
    assert "\n" not in str(info.value)
    assert isinstance(info.value, RigError)  # the CLI's one-line error path
    with pytest.raises(ControlConfigError, match="kp"):
        make_controller("pid", PAPER, {"kp": -1.0})
    with pytest.raises(ControlConfigError, match="phi"):
        make_controller("smc", PAPER, {"phi": "wide"})
    with pytest.raises(ControlConfigError, match="lqr"):
        make_controller("lqr", PAPER)
    with pytest.raises(ControlConfigError, match="untuned"):
        make_controller("pid", PAPER, gain_set="untuned")


def test_gain_file_errors_name_file_and_key(tmp_path):
    good = tmp_path / "g.toml"
    good.write_text("[pid]\nkp = 10.0\nki = 0.0\nkd = 0.0\n")
    assert make_controller("pid", PAPER, gain_set=str(good)).kp == 10.0
    bad = tmp_path / "bad.toml"
    bad.write_text("[pid]\nkp = 10.0\nki = 0.0\nkd = 0.0\nkq = 1.0\n")
    with pytest.raises(ControlConfigError, match=r"bad\.toml.*kq"):
        load_gain_set(str(bad))
    missing = tmp_path / "missing.toml"
    missing.write_text("[pid]\nkp = 10.0\n")
    with pytest.raises(ControlConfigError, match="ki: missing"):
        load_gain_set(str(missing))
    with pytest.raises(ControlConfigError, match=r"\[absmc\]: missing"):
        make_controller("absmc", PAPER, gain_set=str(good))
    with pytest.raises(ControlConfigError, match=r"absent\.toml: no such file"):
        load_gain_set(str(tmp_path / "absent.toml"))


@pytest.mark.parametrize("plant", ["paper", "bench"])
def test_b0_is_the_plants_law_with_its_floor(plant):
    p = load_plant(plant)
    m = ModelTerms(p, 0.05)
    for pl in (-1.3e7, -5e6, 0.0, 3e6, 1.25e7, 1.3e7, 2e7):
        for sgn in (1.0, -1.0):
            assert m.b0(pl, sgn) == pytest.approx(p.b0(pl, sgn, 0.05), rel=1e-12)
    assert m.b0(2e7, 1.0) == pytest.approx(m.b0(0.0, 1.0) * math.sqrt(0.05))
    assert (m.a1, m.a2) == (p.a1(), p.a2())
    assert p.a1() > 0 and p.a2() > 0


def test_absmc_adaptation_is_projected_and_frozen_while_saturated():
    c = make_controller("absmc", PAPER, {"gamma": 1e7, "F_max": 500.0}, gain_set="paper")
    # Small positive error, unsaturated: F̂ integrates +γσ·dt (σ > 0 for x1 > xd) up to the bound.
    c.step(1e-6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e-3)
    assert not c.saturated and c.sigma > 0.0 and c.F_hat > 0.0
    first = c.F_hat
    assert first == pytest.approx(min(500.0, 1e7 * c.sigma * 1e-3))
    for _ in range(50):
        c.step(1e-6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e-3)
    assert c.F_hat == 500.0
    # Saturated: frozen, whatever σ says.
    c.step(-0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e-3)
    assert c.saturated and c.sigma < 0.0 and c.F_hat == 500.0
    c.reset()
    assert c.F_hat == 0.0 and c.sigma == 0.0 and not c.saturated


def test_pid_conditional_integration():
    c = make_controller("pid", PAPER, {"kp": 1000.0, "ki": 100.0, "kd": 0.0}, gain_set="paper")
    for _ in range(100):  # e = 0.1 m, u_raw = 100 V: saturated, error pushes further -> hold
        c.step(0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 1e-3)
    assert c.saturated and c.integral == 0.0
    c.step(0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0, 1e-3)  # 10 V: linear, integrates
    assert not c.saturated and c.integral == pytest.approx(1e-5)
    c.integral = 1.0  # wound up (ki·I = 100 V) with the error now reversed: allowed to unwind
    c.step(0.0, 0.0, 0.0, -0.001, 0.0, 0.0, 0.0, 0.0, 1e-3)
    assert c.saturated and c.integral == pytest.approx(1.0 - 1e-6)
    c.reset()
    assert c.integral == 0.0


def test_observer_error_poles_are_placed():
    obs = Observer(PAPER, bandwidth_hz=50.0, dt=1e-3)
    assert isinstance(obs, StateEstimator)
    target = math.exp(-2.0 * math.pi * 50.0 * 1e-3)
    # A triple pole is ill-conditioned numerically: check the characteristic polynomial.
    assert np.allclose(np.poly(obs.error_poles()), np.poly([target] * 3), atol=1e-9)


def test_observer_is_exact_on_a_noise_free_model_trajectory():
    # Piston accelerating uniformly under a constant PL against no spring/damper mismatch:
    # with the model's own physics the estimate locks on (d -> 0) and tracks v exactly.
    obs = Observer(PAPER, bandwidth_hz=40.0, dt=1e-3)
    p = PAPER
    pl = 1e5
    acc = p.A * pl / p.m  # at y = v = 0 …
    obs.reset(0.0, pl)
    y = v = 0.0
    dt = 1e-4
    for _k in range(3000):  # … integrate the model finely: m·ÿ = A·PL − B·ẏ − K·y
        for _ in range(10):
            a = (p.A * pl - p.B * v - p.K * y) / p.m
            v += a * dt
            y += v * dt
        obs.update(y, pl)
    assert obs.x2 == pytest.approx(v, rel=2e-3)
    assert obs.x3 == pytest.approx((p.A * pl - p.B * v - p.K * y) / p.m, abs=2e-3 * acc)
    assert abs(obs.d) < 1e-2 * acc


def test_friction_feedforward_is_the_models_friction_along_the_reference():
    # d/dt of (Fc/m)·s(ẋd), s linear within ±FRICTION_ZONE: nonzero only while the reference
    # reverses, nothing at rest, and nothing at all for a model without friction (`paper`).
    bench = ModelTerms(load_plant("bench"), 0.05)
    rate = 100.0 / 220.0 / FRICTION_ZONE
    assert bench.friction_jerk(0.0, 5.0) == pytest.approx(rate * 5.0)
    assert bench.friction_jerk(0.5 * FRICTION_ZONE, -2.0) == pytest.approx(-rate * 2.0)
    assert bench.friction_jerk(FRICTION_ZONE, 5.0) == 0.0
    assert bench.friction_jerk(-2.0 * FRICTION_ZONE, 5.0) == 0.0
    assert bench.friction_jerk(0.0, 0.0) == 0.0
    paper = ModelTerms(load_plant("paper"), 0.05)
    assert paper.friction_jerk(0.0, 5.0) == 0.0


@pytest.mark.parametrize("name", ["absmc", "smc"])
def test_both_sliding_mode_laws_feed_the_friction_forward(name):
    # The same state inside the zone, a model with and without its friction: the laws'
    # numerators (u·b0, b0 the same for the same sign) differ by exactly friction_jerk.
    bench = dataclasses.replace(load_plant("bench"), valve_bw_hz=0.0)  # no valve inverse
    knows = make_controller(name, bench, None, gain_set="bench")
    blind = make_controller(name, dataclasses.replace(bench, coulomb=0.0), None,
                            gain_set="bench")
    state = (0.0, 0.0, 0.0, 0.0, 0.001, 5.0, 0.0, 0.0, 1e-3)
    u_knows, u_blind = knows.step(*state), blind.step(*state)
    assert u_knows > u_blind > 0.0 and not knows.saturated
    b0 = knows.model.b0(0.0, 1.0)
    assert (u_knows - u_blind) * b0 == pytest.approx(knows.model.friction_jerk(0.001, 5.0))
