"""Closed-loop simulations of the controllers on the plant: the σ identity, one test per
erratum showing that the printed form behaves differently, paper-vs-bench gains, the observer.

Each loop is the bench's cycle without the CAN stack: every 1 ms sample the plant (quantised
position on 16 bits over the stroke, PL), estimate, control, then plant.advance(u, 1 ms).
Runs are ≤ 3 s of plant time.
"""

import copy
import dataclasses
import math

import numpy as np
import pytest

from rig.control import ABSMC, IdealState, ModelTerms, Observer, make_controller
from rig.metrics import step_metrics, tracking_indices
from rig.plant import Plant, load_plant
from rig.trajectory import make_reference

DT = 1e-3
PAPER = load_plant("paper")
BENCH = load_plant("bench")
SINE = make_reference("sine")  # 60 sin 2πt mm, C3 ramp over 0.5 s


def simulate(ctrl, plant_params, ref=SINE, duration=2.0, observer_hz=None, force=0.0,
             drop_every=0, period=DT):  # fmt: skip
    """Run the loop; return t, xd, y, u and the velocity estimate error as arrays.

    `period` below 1 ms approximates the continuous-time law the paper derives, where the
    zero-order hold's half-period lag no longer hides small terms of the law.
    """
    plant = Plant(plant_params, dt=1e-4)
    q = plant_params.stroke / 65536.0
    est = IdealState(plant) if observer_hz is None else Observer(PAPER, observer_hz, period)
    est.reset(plant.y, plant.PL)
    ctrl.reset()
    n = round(duration / period)
    out = {k: np.zeros(n) for k in ("t", "xd", "y", "u", "v_err", "F_hat")}
    for k in range(n):
        t = k * period
        if drop_every and k % drop_every == drop_every - 1:
            est.predict(plant.PL)
        else:
            est.update(round(plant.y / q) * q, plant.PL)
        xd, xd1, xd2, xd3 = ref.sample(t)
        u = ctrl.step(est.x1, est.x2, est.x3, xd, xd1, xd2, xd3, plant.PL, period)
        out["t"][k], out["xd"][k], out["y"][k], out["u"][k] = t, xd, plant.y, u
        out["v_err"][k] = est.x2 - plant.v
        out["F_hat"][k] = ctrl.F_hat
        plant.advance(u, period, force)
    return out


def indices(run, t0=1.0):
    return tracking_indices(run["t"], run["xd"], run["y"], window=(t0, math.inf))


def hf_rms(u, t0_samples=1000, f_cut=30.0):
    """RMS [V] of the valve command's content above f_cut, after the first second."""
    x = u[t0_samples:] - np.mean(u[t0_samples:])
    spec = np.fft.rfft(x)
    f = np.fft.rfftfreq(x.size, DT)
    return float(np.sqrt(2.0 * np.sum(np.abs(spec[f > f_cut]) ** 2)) / x.size)


class PrintedABSMC(ABSMC):
    """The ABSMC with any one of the paper's printed errors switched back on (test-only).

    z3_xd1: eq 16's ẋd in z3; ff_xd2: ẍd instead of x⃛d fed forward (eqs 21/32);
    c2_z2dd: c2·z̈2 instead of c2·ż2, z̈2 taken by backward difference of ż2 (the printed law
    contains u through z̈2, so this is how a literal implementation has to compute it).
    """

    __slots__ = ("c2_z2dd", "dz2_prev", "ff_xd2", "z3_xd1")

    def __init__(self, model, gains, z3_xd1=False, ff_xd2=False, c2_z2dd=False):
        super().__init__(model, gains)
        self.z3_xd1, self.ff_xd2, self.c2_z2dd = z3_xd1, ff_xd2, c2_z2dd
        self.dz2_prev = 0.0

    def step(self, x1, x2, x3, xd, xd1, xd2, xd3, PL, dt):
        c1, c2, k1, k2, h, m = self.c1, self.c2, self.k1, self.k2, self.h, self.model
        z1, dz1, ddz1 = x1 - xd, x2 - xd1, x3 - xd2
        z2, dz2 = dz1 + c1 * z1, ddz1 + c1 * dz1
        z3 = x3 + c2 * z2 + c1 * dz1 + z1 - (xd1 if self.z3_xd1 else xd2)
        sigma = k1 * z1 + k2 * z2 + z3
        sat = max(-1.0, min(1.0, sigma / self.phi))
        c2_term = c2 * (dz2 - self.dz2_prev) / dt if self.c2_z2dd else c2 * dz2
        self.dz2_prev = dz2
        num = (m.a1 * x2 + m.a2 * x3 + (xd2 if self.ff_xd2 else xd3) - self.F_hat - k1 * dz1
               - k2 * dz2 - c2_term - c1 * ddz1 - dz1 - h * (sigma + self.beta * sat))  # fmt: skip
        u_raw = num / m.b0(PL, 1.0 if num >= 0.0 else -1.0)
        u = max(-m.u_max, min(m.u_max, u_raw))
        self.u_raw, self.sigma, self.saturated = u_raw, sigma, u != u_raw
        if not self.saturated:
            self.F_hat = max(-self.F_max, min(self.F_max, self.F_hat + self.gamma * sigma * dt))
        return u


def absmc(gain_set="paper", **overrides):
    return make_controller("absmc", PAPER, overrides or None, gain_set=gain_set)


def printed(gain_set="paper", **flags):
    from rig.control.gains import resolve_gains

    g = resolve_gains("absmc", gain_set)
    return PrintedABSMC(ModelTerms(PAPER, g["b0_floor"]), g, **flags)


# --- the corrected law ------------------------------------------------------------------------


def test_sigma_closed_loop_identity_holds_on_the_plant():
    """σ' = F − F̂ − h(σ + β·sat(σ/φ)), F = −4AβeCt·PL/(m·Vt) on the ideal plant with f = 0."""
    p = PAPER
    ctrl = absmc(gamma=5e3)  # adaptation on, so F̂ ≠ 0 in the identity
    plant = Plant(p, dt=1e-4)
    ctrl.reset()
    checked = 0

    def sigma_at(pl, t):
        xd, xd1, xd2, _ = SINE.sample(t)
        c1, c2 = ctrl.c1, ctrl.c2
        z1, dz1, ddz1 = pl.y - xd, pl.v - xd1, pl.acc() - xd2
        z2 = dz1 + c1 * z1
        return ctrl.k1 * z1 + ctrl.k2 * z2 + ddz1 + c1 * dz1 + z1 + c2 * z2

    for k in range(1500):
        t = k * DT
        xd, xd1, xd2, xd3 = SINE.sample(t)
        f_hat = ctrl.F_hat
        u = ctrl.step(plant.y, plant.v, plant.acc(), xd, xd1, xd2, xd3, plant.PL, DT)
        if k % 97 == 50 and not ctrl.saturated:
            sigma = ctrl.sigma
            assert sigma == pytest.approx(sigma_at(plant, t), rel=1e-9, abs=1e-9)
            # Richardson-extrapolated forward difference over a tiny step with u held.
            rates = []
            for delta in (2e-7, 1e-7):
                trial = copy.deepcopy(plant)
                trial.advance(u, delta)
                rates.append((sigma_at(trial, t + delta) - sigma) / delta)
            measured = 2.0 * rates[1] - rates[0]
            F = -4.0 * p.A * p.beta_e * p.Ct * plant.PL / (p.m * p.Vt)
            sat = max(-1.0, min(1.0, sigma / ctrl.phi))
            predicted = F - f_hat - ctrl.h * (sigma + ctrl.beta * sat)
            scale = abs(ctrl.h * sigma) + abs(F) + abs(f_hat) + 1.0
            assert abs(measured - predicted) < 1e-4 * scale, (t, measured, predicted)
            checked += 1
        plant.advance(u, DT)
    assert checked >= 10
    assert abs(ctrl.F_hat) > 1e-3


def test_paper_plant_absmc_and_smc_far_better_than_pid():
    results = {
        name: indices(simulate(make_controller(name, PAPER, gain_set="paper"), PAPER))
        for name in ("absmc", "smc", "pid")
    }
    pid = results["pid"]
    assert pid["M_e_mm"] > 10.0  # Kp = 40 V/m is far too weak (ERRATA)
    for name in ("absmc", "smc"):
        assert results[name]["M_e_mm"] < pid["M_e_mm"] / 1000.0, results
        assert results[name]["mu_e_mm"] < pid["mu_e_mm"] / 1000.0, results


def test_bench_plant_paper_gains_limit_cycle_and_bench_gains_do_not():
    for name in ("absmc", "smc"):
        paper = simulate(make_controller(name, PAPER, gain_set="paper"), BENCH, observer_hz=50.0)
        bench = simulate(make_controller(name, PAPER, gain_set="bench"), BENCH, observer_hz=50.0)
        # ERRATA: ~60 Hz limit cycle with ±15 V on the valve under the paper's gains.
        assert hf_rms(paper["u"]) > 3.0, name
        assert hf_rms(bench["u"]) < 0.1, name
        assert indices(bench)["M_e_mm"] < 0.5, name
        assert indices(bench)["M_e_mm"] < indices(paper)["M_e_mm"], name


def test_adaptation_matters_at_bench_gamma_not_at_the_papers():
    """γ = 0.1 (the paper's) leaves F̂ ≈ 0 in a run of seconds; γ = 5e3 halves the error."""
    slow = simulate(absmc("bench", gamma=0.1), BENCH, observer_hz=50.0)
    fast = simulate(absmc("bench"), BENCH, observer_hz=50.0)
    assert np.max(np.abs(slow["F_hat"])) < 0.1
    assert np.max(np.abs(fast["F_hat"])) > 100.0
    assert indices(fast)["mu_e_mm"] < 0.5 * indices(slow)["mu_e_mm"]


def test_step_response_on_the_bench():
    ref = make_reference("step", amplitude_m=0.05, prefilter_hz=2.0)
    run = simulate(absmc("bench"), BENCH, ref=ref, duration=2.5, observer_hz=50.0)
    m = step_metrics(run["t"], run["y"], y_initial=0.0, y_final=0.05)
    assert m["overshoot_pct"] < 2.0
    assert m["settling_time_s"] < 1.0  # the prefiltered command itself needs 0.72 s
    assert m["steady_state_error_mm"] < 0.05


# --- one test per erratum: the printed form is measurably worse ---------------------------------


def test_printed_form_of_the_test_class_equals_the_product_when_all_flags_are_off():
    a, b = absmc(gamma=5e3), printed()
    b.gamma = 5e3
    for t in np.linspace(0.1, 1.0, 20):
        xd = SINE.sample(t)
        state = (xd[0] + 1e-5, xd[1] - 1e-3, xd[2] + 0.01)
        assert a.step(*state, *xd, 2e5, DT) == pytest.approx(b.step(*state, *xd, 2e5, DT))
        assert a.F_hat == pytest.approx(b.F_hat)


def test_printed_a1_a2_signs_track_much_worse():
    good = indices(simulate(absmc(), PAPER))
    ctrl = absmc()
    ctrl.model.a1, ctrl.model.a2 = -ctrl.model.a1, -ctrl.model.a2  # eq 5 as printed
    bad = indices(simulate(ctrl, PAPER))
    assert bad["M_e_mm"] > 100.0 * good["M_e_mm"]


def test_printed_adaptation_sign_runs_away():
    good = simulate(absmc("bench"), BENCH, observer_hz=50.0)
    ctrl = absmc("bench")
    ctrl.gamma = -ctrl.gamma  # eq 31 as printed: dF̂/dt = −γσ
    bad = simulate(ctrl, BENCH, observer_hz=50.0)
    assert np.max(np.abs(bad["F_hat"])) == ctrl.F_max  # driven onto the projection bound
    assert indices(bad)["M_e_mm"] > 10.0 * indices(good)["M_e_mm"]


def test_printed_xd1_in_z3_leaves_a_tracking_error():
    good = indices(simulate(absmc(), PAPER))
    bad = indices(simulate(printed(z3_xd1=True), PAPER))
    assert bad["M_e_mm"] > 5.0 * good["M_e_mm"]


def test_printed_xd2_feedforward_instead_of_jerk():
    """Feeding ẍd forward where x⃛d belongs leaves (ẍd − x⃛d)/h in σ.

    The term is small next to the leakage part of F (~75 m/s³ here) and the 1 ms hold, so the
    test removes both: a leak-free plant (F = 0 exactly) and a 0.2 ms period.
    """
    no_leak = dataclasses.replace(PAPER, name="paper-no-leak", Ct=0.0)
    good = indices(simulate(absmc(), no_leak, period=2e-4))
    bad = indices(simulate(printed(ff_xd2=True), no_leak, period=2e-4))
    assert bad["M_e_mm"] > 4.0 * good["M_e_mm"]


def test_printed_c2_z2ddot_term_destabilises():
    good = simulate(absmc(), PAPER)
    bad = simulate(printed(c2_z2dd=True), PAPER)
    # z̈2 carries x3' and so u itself: c2·z̈2 is a derivative feedback of the law's own output,
    # and the loop bangs between the rails instead of tracking.
    assert hf_rms(bad["u"]) > 10.0 and hf_rms(good["u"]) < 0.01
    assert indices(bad)["M_e_mm"] > 1000.0 * indices(good)["M_e_mm"]


def test_printed_smc_without_1_over_b0_bangs_the_valve():
    """The printed SMC puts m/s³ on a volt output: it saturates and tracks worse."""
    sane = simulate(make_controller("smc", PAPER, gain_set="paper"), PAPER)

    class PrintedSMC:
        name, F_hat, sigma, u_raw, saturated = "smc-printed", 0.0, 0.0, 0.0, False

        def __init__(self):
            self.inner = make_controller("smc", PAPER, gain_set="paper")

        def reset(self):
            self.inner.reset()

        def step(self, x1, x2, x3, xd, xd1, xd2, xd3, PL, dt):
            s = self.inner
            s.step(x1, x2, x3, xd, xd1, xd2, xd3, PL, dt)  # for σ
            z1, dz1 = x1 - xd, x2 - xd1
            z2 = dz1 + s.c1 * z1
            z3 = x3 - xd2 + s.c1 * dz1 + z1 + s.c2 * z2
            m = s.model
            u = (m.a1 * x2 + m.a2 * x3 + xd2 - s.k_z1 * z1 - s.k_z3 * z3
                 - s.k_sw * math.copysign(1.0, s.sigma))  # fmt: skip
            self.saturated = abs(u) > 24.0
            return max(-24.0, min(24.0, u))

    bad = simulate(PrintedSMC(), PAPER)
    assert np.mean(np.abs(bad["u"]) >= 24.0) > 0.3
    assert indices(bad)["M_e_mm"] > 100.0 * indices(sane)["M_e_mm"]


def test_pid_gains_in_volt_per_mm_are_unstable():
    per_m = simulate(make_controller("pid", PAPER, gain_set="paper"), PAPER)
    per_mm = simulate(make_controller("pid", PAPER, {"kp": 40e3, "ki": 1e3, "kd": 200.0},
                                      gain_set="paper"), PAPER)  # fmt: skip
    # Read in V/mm the loop oscillates: ~±15 V of chatter above 30 Hz on the valve.
    assert hf_rms(per_mm["u"]) > 5.0 and hf_rms(per_m["u"]) < 0.01


# --- state estimation --------------------------------------------------------------------------


def test_observer_tracks_velocity_from_quantised_position():
    run = simulate(absmc("bench"), BENCH, observer_hz=50.0)
    v_amp = 0.06 * 2.0 * math.pi
    err = run["v_err"][500:]
    assert np.sqrt(np.mean(err**2)) < 0.02 * v_amp
    assert indices(run)["M_e_mm"] < 0.5


def test_observer_converges_from_a_wrong_start_and_rides_through_missing_feedback():
    plant = Plant(BENCH, dt=1e-4, y0=0.02)
    obs = Observer(PAPER, 50.0, DT)
    obs.reset(0.0, 0.0)  # wrong position and pressure
    q = BENCH.stroke / 65536.0
    for k in range(300):
        u = 2.0 * math.sin(2.0 * math.pi * 3.0 * k * DT)
        if k % 5 == 4:
            obs.predict(plant.PL)
        else:
            obs.update(round(plant.y / q) * q, plant.PL)
        if k == 0:
            assert abs(obs.x1 - plant.y) > 1e-3
        plant.advance(u, DT)
    assert abs(obs.x1 - plant.y) < 5 * q + abs(plant.v) * DT
    assert abs(obs.x2 - plant.v) < 0.02 * max(abs(plant.v), 0.05)


def _x3_error(model, cycles: int = 2000) -> float:
    """rms of x3 − the plant's acceleration, the bench plant (100 N Coulomb) driven open loop
    by a 4 Hz sine on the valve: a velocity reversal every 125 ms."""
    plant = Plant(BENCH, dt=1e-4)
    obs = Observer(model, 40.0, DT)
    obs.reset(0.0, 0.0)
    q = BENCH.stroke / 65536.0
    errors = []
    for k in range(cycles):
        obs.update(round(plant.y / q) * q, plant.PL)
        if k >= 500:
            errors.append(obs.x3 - plant.acc())
        plant.advance(1.0 * math.sin(2.0 * math.pi * 4.0 * k * DT), DT)
    return float(np.sqrt(np.mean(np.square(errors))))


def test_observer_that_knows_the_coulomb_friction_follows_the_reversals():
    # The same observer without the friction term (coulomb = 0: the paper model's form) has
    # only its disturbance state to follow each 2·Fc/m step of the acceleration.
    knows = _x3_error(BENCH)
    blind = _x3_error(dataclasses.replace(BENCH, coulomb=0.0))
    assert blind > 0.1  # m/s²: the steps are there to follow (2·100 N / 220 kg = 0.9 m/s²)
    assert knows < 0.5 * blind


def test_the_law_that_feeds_the_friction_forward_tracks_the_sine_reversals_closer():
    # The bench plant has 100 N of Coulomb friction; ABSMC with the true state and a model
    # that knows it, against the same model without it (a1, a2 and b0 are the same).
    def sine_peak(model):
        run = simulate(make_controller("absmc", model, None, gain_set="bench"), BENCH,
                       duration=3.0)
        return indices(run)["M_e_mm"]

    assert sine_peak(BENCH) < 0.8 * sine_peak(dataclasses.replace(BENCH, coulomb=0.0))


def _rest_spread(params, seconds=4.0, noise=4e-6):
    """The position's spread [µm] at rest after a 50 mm step, the observer and the law both
    believing the plant, 4 µm of sensor noise: a loop that hunts shows tens of µm."""
    rng = np.random.default_rng(1)
    plant = Plant(params, dt=1e-4)
    q = params.stroke / 65536.0
    est = Observer(params, 40.0, DT)
    est.reset(plant.y, plant.PL)
    ctrl = make_controller("absmc", params, {"valve_inverse": 1}, gain_set="bench")
    ref = make_reference("step", amplitude_m=0.05, prefilter_hz=2.0, t_step_s=0.5)
    rest = []
    for k in range(round(seconds / DT)):
        est.update(round((plant.y + noise * rng.standard_normal()) / q) * q, plant.PL)
        plant.advance(ctrl.step(est.x1, est.x2, est.x3, *ref.sample(k * DT), plant.PL, DT), DT)
        if k * DT > 2.5:
            rest.append(plant.y)
    return float(np.std(rest)) * 1e6


def test_a_loop_that_knows_200_n_of_friction_and_its_valve_holds_still_at_rest():
    # The observer's friction zone (0.25·ωo) and the laws' friction feed-forward and valve
    # inverse, all active; with the zone at 1·ωo this loop hunts (~75 µm).
    slow = dataclasses.replace(BENCH, valve_bw_hz=80.0, delay_s=4e-4, coulomb=200.0)
    assert _rest_spread(slow) < 10.0


def test_missing_feedback_every_tenth_cycle_keeps_the_loop_on_track():
    run = simulate(absmc("bench"), BENCH, observer_hz=50.0, drop_every=10)
    assert indices(run)["M_e_mm"] < 0.5
    assert hf_rms(run["u"]) < 0.2
