"""Validation of the hydraulic plant against an independent reference and against the physics.

The reference is the model written directly from paper eqs (1)-(4) (corrected), integrated by
scipy's DOP853 at tight tolerances, one zero-order-hold interval at a time (the plant holds u
constant over each advance() call, so the reference must too).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from rig.plant import Plant, PlantParams, load_plant
from rig.plant.delay import DelayLine

PAPER = load_plant("paper")
BENCH = load_plant("bench")
# The bench's servo valve alone: no friction and no delay, so the model stays a smooth ODE.
BENCH_VALVE = dataclasses.replace(BENCH, coulomb=0.0, delay_s=0.0)


def reference_rhs(p: PlantParams, u: float, f: float):
    """d/dt of [y, v, PL] (ideal valve) or [y, v, PL, xv, xv'] straight from the equations."""
    omega = 2.0 * math.pi * p.valve_bw_hz

    def rhs(_t, x):
        y, v, pl = x[0], x[1], x[2]
        xv = x[3] if p.valve_bw_hz > 0 else p.ksv * u
        drop = p.Ps - np.sign(xv) * pl
        ql = p.Cd * p.w * xv * math.sqrt(abs(drop) / p.rho) * np.sign(drop)
        dpl = 4.0 * p.beta_e / p.Vt * (-p.A * v - p.Ct * pl + ql)
        acc = (p.A * pl - p.B * v - p.K * y - f) / p.m
        if p.valve_bw_hz == 0:
            return [v, acc, dpl]
        xv_acc = omega**2 * (p.ksv * u - xv) - 2.0 * p.valve_zeta * omega * x[4]
        return [v, acc, dpl, x[4], xv_acc]

    return rhs


def simulate_both(p: PlantParams, inputs: list[float], period: float = 1e-3):
    """Run the plant and the reference over the same held inputs; return (plant, ref) arrays."""
    plant = Plant(p)
    n_states = 5 if p.valve_bw_hz > 0 else 3
    x = np.zeros(n_states)
    atol = np.array([1e-14, 1e-13, 1e-5, 1e-17, 1e-14])[:n_states]
    ours, ref = [], []
    for u in inputs:
        plant.advance(u, period)
        sol = solve_ivp(reference_rhs(p, u, 0.0), (0.0, period), x, method="DOP853",
                        rtol=1e-12, atol=atol)
        x = sol.y[:, -1]
        ours.append((plant.y, plant.v, plant.PL))
        ref.append(x[:3])
    return np.array(ours), np.array(ref)


def relative_error(ours: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Max error of each state over the run, relative to that state's largest magnitude."""
    return np.abs(ours - ref).max(axis=0) / np.abs(ref).max(axis=0)


STEP = [0.5] * 300
SINE = [1.0 * math.sin(2.0 * math.pi * 3.0 * k * 1e-3) for k in range(400)]


@pytest.mark.parametrize(
    ("params", "inputs", "tol"),
    [
        (PAPER, STEP, 1e-9),
        (PAPER, SINE, 1e-9),
        (BENCH_VALVE, STEP, 2e-9),
        # With spool dynamics xv crosses zero inside a step, where the orifice law switches
        # between sqrt(Ps − PL) and sqrt(Ps + PL): a kink RK4 integrates to O(h²) only.
        (BENCH_VALVE, SINE, 1e-7),
    ],
    ids=["paper-step", "paper-sine", "bench-valve-step", "bench-valve-sine"],
)
def test_matches_solve_ivp(params, inputs, tol):
    ours, ref = simulate_both(params, inputs)
    err = relative_error(ours, ref)
    assert np.abs(ref[:, 0]).max() > 5e-3  # the run really moves the piston
    assert err.max() < tol, err


def test_reference_catches_a_wrong_model():
    """The comparison is sharp enough to see the paper's printed Ps (1.3e8) instead of 1.3e7."""
    wrong = dataclasses.replace(PAPER, Ps=1.3e8)
    plant = Plant(wrong)
    for u in STEP[:50]:
        plant.advance(u, 1e-3)
    _, ref = simulate_both(PAPER, STEP[:50])
    assert abs(plant.y - ref[-1, 0]) > 1e-3 * abs(ref[-1, 0])


@pytest.mark.parametrize(("u", "ideal_tol"), [(0.05, 0.015), (-0.05, 0.015), (0.5, 0.03)])
def test_no_load_velocity_gain(u, ideal_tol):
    """With no spring, a constant input gives v = Kq·u/A (Kq = Cd·w·ksv·sqrt(Ps/ρ)) up to the
    leakage (Ct·B/A² = 1.2 %) and the drop of the valve pressure by PL = B·v/A (1.6 % at 0.5 V)."""
    p = dataclasses.replace(PAPER, K=0.0)
    plant = Plant(p, y0=p.y_min if u > 0 else p.y_max)
    plant.advance(u, 1.5)
    kq = p.Cd * p.w * p.ksv * math.sqrt(p.Ps / p.rho)
    v_ideal = kq * u / p.A
    assert plant.v == pytest.approx(v_ideal, rel=ideal_tol)
    assert plant.v != pytest.approx(v_ideal, rel=0.005)  # the leakage is in the model

    # Exact steady state: A·v + Ct·PL = Kq·u·sqrt(1 − sgn(u)·PL/Ps) with PL = B·v/A.
    def balance(v):
        pl = p.B * v / p.A
        return p.A * v + p.Ct * pl - kq * u * math.sqrt(1.0 - math.copysign(1.0, u) * pl / p.Ps)

    v_exact = brentq(balance, 0.0, 2.0 * v_ideal) if u > 0 else brentq(balance, 2 * v_ideal, 0)
    assert plant.v == pytest.approx(v_exact, rel=1e-6)
    assert plant.acc() == pytest.approx(0.0, abs=1e-6)


def zero_crossing_frequency(t: np.ndarray, x: np.ndarray) -> float:
    """Oscillation frequency [Hz] from linearly interpolated zero crossings of x."""
    idx = np.nonzero(np.signbit(x[:-1]) != np.signbit(x[1:]))[0]
    tz = t[idx] - x[idx] * (t[idx + 1] - t[idx]) / (x[idx + 1] - x[idx])
    return 0.5 / np.mean(np.diff(tz))


def test_hydraulic_natural_frequency():
    """A small force step with the valve closed rings at the hydraulic natural frequency.

    The acceleration is used, not the velocity: leakage lets the loaded piston drift at a
    velocity comparable to the ringing, but at an almost constant one.
    """
    p = PAPER
    plant = Plant(p)
    t, a = [], []
    for _ in range(4000):
        plant.advance(0.0, 1e-4, 20.0)
        t.append(plant.time)
        a.append(plant.acc())
    t, a = np.array(t), np.array(a)
    measured = zero_crossing_frequency(t, a)
    kp = 4 * p.beta_e / p.Vt
    linear = np.array([[0, 1, 0], [-p.K / p.m, -p.B / p.m, p.A / p.m], [0, -kp * p.A, -kp * p.Ct]])
    damped = np.abs(np.linalg.eigvals(linear).imag).max() / (2 * math.pi)
    assert measured == pytest.approx(damped, rel=2e-3)
    assert measured == pytest.approx(p.omega_h() / (2 * math.pi), rel=0.02)
    assert p.omega_h() / (2 * math.pi) == pytest.approx(13.4, abs=0.05)
    # ζh ≈ 0.12 from the logarithmic decrement of successive acceleration peaks
    peaks = [i for i in range(1, 3000) if a[i - 1] < a[i] > a[i + 1]]
    ratios = a[peaks[:-1]] / a[peaks[1:]]
    delta = float(np.mean(np.log(ratios)))
    zeta = delta / math.sqrt(4 * math.pi**2 + delta**2)
    assert zeta == pytest.approx(0.12, abs=0.01)


def test_steady_state_under_load_force():
    """At rest under a constant force the piston force balances the spring and the load,
    A·PL = K·y + f, with PL where the valve flow equals the leakage (here a leakier variant so
    that the slow leakage mode settles within the test)."""
    p = dataclasses.replace(PAPER, Ct=1e-10)
    u, f = 1.0, 300.0
    plant = Plant(p)
    plant.advance(u, 4.0, f)
    assert abs(plant.v) < 1e-9
    piston_force = p.A * plant.PL
    assert piston_force == pytest.approx(p.K * plant.y + f, rel=1e-9)
    cq_xv = p.Cd * p.w * p.ksv * u / math.sqrt(p.rho)
    pl_exact = brentq(lambda pl: cq_xv * math.sqrt(p.Ps - pl) - p.Ct * pl, 0.0, p.Ps)
    load_pressure = plant.PL
    assert load_pressure == pytest.approx(pl_exact, rel=1e-7)
    assert plant.pA - plant.pB == pytest.approx(plant.PL)
    assert plant.pA + plant.pB == pytest.approx(p.Ps)


def test_friction_sticks_below_breakaway_and_slides_above():
    """The bench's 100 N static friction holds the piston exactly while the net force stays
    below it, and lets go once it is exceeded. (Without leakage: with it, the loaded oil
    leaks away and the piston creeps in stick-slip, as it should.)"""
    p = dataclasses.replace(BENCH, delay_s=0.0, Ct=0.0)
    plant = Plant(p)
    plant.advance(0.0, 0.1, 60.0)
    assert plant.y == 0.0 and plant.v == 0.0 and plant.acc() == 0.0
    plant.advance(0.0, 0.05, 150.0)
    # 50 N beyond the friction against the oil column's ~1e6 N/m: tens of micrometres
    assert plant.y < -2e-5
    # steady under friction: the residual force lies inside the friction band
    plant.advance(0.0, 2.0, 150.0)
    assert plant.v == 0.0
    assert abs(p.A * plant.PL - p.K * plant.y - 150.0) <= p.coulomb


def test_friction_converges_with_step():
    """Stick-slip decided at step boundaries converges as the step shrinks (first order at the
    transitions): dt = 0.1 ms is within 5e-4 of a 1 µs reference on a stick-slip sine."""
    p = dataclasses.replace(BENCH, delay_s=0.0)

    def run(dt):
        plant = Plant(p, dt=dt)
        out = []
        for k in range(300):
            plant.advance(0.3 * math.sin(2 * math.pi * 4 * k * 1e-3), 1e-3)
            out.append(plant.y)
        return np.array(out)

    fine, coarse = run(1e-6), run(1e-4)
    assert np.abs(coarse - fine).max() < 5e-4 * np.abs(fine).max()


@pytest.mark.parametrize("params", [PAPER, BENCH], ids=["paper", "bench"])
def test_end_stops_hold(params):
    supply = params.Ps
    plant = Plant(params)
    for _ in range(1500):
        plant.advance(5.0, 1e-3)
        assert params.y_min <= plant.y <= params.y_max
    assert plant.y == params.y_max and plant.v == 0.0 and plant.acc() == 0.0
    # the valve keeps pushing: pressure builds towards the supply, the piston stays
    load_pressure = plant.PL  # (a local: ruff reads an upper-case attribute as a constant)
    assert load_pressure > 0.95 * supply
    # a force into the stop changes nothing; one pulling away beyond A·PL frees it
    plant.advance(5.0, 0.2, -1000.0)
    assert plant.y == params.y_max and plant.v == 0.0
    plant.advance(5.0, 0.05, 1.2 * params.A * params.Ps)
    assert plant.y < params.y_max and plant.v < 0.0
    for _ in range(1500):
        plant.advance(-8.0, 1e-3)
        assert params.y_min <= plant.y <= params.y_max
    assert plant.y == params.y_min and plant.v == 0.0
    load_pressure = plant.PL
    assert load_pressure < -0.95 * supply
    assert plant.pB > 0.97 * supply and plant.pA < 0.03 * supply


def test_random_inputs_stay_in_stroke():
    rng = np.random.default_rng(7)
    plant = Plant(BENCH)
    for u, f in zip(rng.uniform(-24, 24, 3000), rng.uniform(-3000, 3000, 3000), strict=True):
        plant.advance(float(u), float(rng.uniform(0, 2e-3)), float(f))
        assert BENCH.y_min <= plant.y <= BENCH.y_max
        assert abs(plant.xv) <= BENCH.ksv * BENCH.u_max


def record(params: PlantParams, inputs: list[float], step: float = 1e-4) -> np.ndarray:
    """Positions after each advance(u, step)."""
    plant = Plant(params)
    ys = []
    for u in inputs:
        plant.advance(u, step)
        ys.append(plant.y)
    return np.array(ys)


def test_delay_shifts_response_by_exactly_the_delay():
    delayed = dataclasses.replace(BENCH, coulomb=0.0)
    prompt = dataclasses.replace(delayed, delay_s=0.0)
    n = 2000
    inputs = [0.0] * 50 + [2.0 * math.sin(2 * math.pi * 5 * k * 1e-4) for k in range(n - 50)]
    y_prompt = record(prompt, inputs)
    y_delayed = record(delayed, inputs)
    shift = round(delayed.delay_s / 1e-4)
    assert shift == 2
    assert np.abs(y_prompt).max() > 1e-3
    # the same steps, shifted; equal up to the rounding of the step length (1 ulp of h)
    scale = np.abs(y_prompt).max()
    np.testing.assert_allclose(y_delayed[shift:], y_prompt[:-shift], rtol=0, atol=1e-12 * scale)
    assert np.all(y_delayed[:50 + shift] == 0.0)


def test_delay_independent_of_call_pattern():
    """Sub-period calls (0.3 ms then 0.7 ms, or irregular) give the same trajectory as 1 ms
    calls when the input is the same function of time."""
    p = dataclasses.replace(BENCH, coulomb=0.0)
    periods = [1.0 if k < 5 else 1.0 + math.sin(0.07 * k) for k in range(300)]
    steady = Plant(p)
    split = Plant(p)
    irregular = Plant(p)
    for u in periods:
        steady.advance(u, 1e-3)
        split.advance(u, 0.3e-3)
        split.advance(u, 0.7e-3)
        for d in (0.13e-3, 0.05e-3, 0.62e-3, 0.2e-3):
            irregular.advance(u, d)
        assert split.y == pytest.approx(steady.y, rel=1e-12, abs=1e-15)
        # other step lengths: equal up to RK4's truncation error (0.1 nm)
        assert irregular.y == pytest.approx(steady.y, abs=1e-10)
    assert abs(steady.y) > 1e-3
    assert irregular.time == pytest.approx(0.3, rel=1e-12)


def test_valve_input_changes_at_a_sub_period_instant_reach_the_spool_after_the_delay():
    p = dataclasses.replace(BENCH, coulomb=0.0)
    plant = Plant(p)
    plant.advance(0.0, 0.3e-3)
    plant.advance(10.0, 0.15e-3)  # delay 0.2 ms: nothing has reached the spool yet
    assert plant.xv == 0.0 and plant.PL == 0.0
    plant.advance(10.0, 0.1e-3)  # 0.05 ms of it has
    assert plant.xv > 0.0


def test_reverse_flow_when_load_pressure_exceeds_supply():
    """|PL| > Ps (a load driving the piston against the valve) makes the flow reverse, which
    the printed sqrt((Ps − sgn(xv)·PL)/ρ) cannot express (it is NaN there)."""
    plant = Plant(PAPER, y0=PAPER.y_max)
    plant.PL = 1.2 * PAPER.Ps
    before = plant.PL
    plant.advance(2.0, 1e-4)
    after = plant.PL
    assert math.isfinite(after) and after < before
    plant.advance(2.0, 0.05)
    settled = plant.PL
    assert settled <= PAPER.Ps
    with pytest.raises(ValueError):
        math.sqrt((PAPER.Ps - 1.2 * PAPER.Ps) / PAPER.rho)


def test_delay_ring_is_bounded_and_keeps_the_latest_input():
    line = DelayLine(1e-3, capacity=4)
    for k in range(10):  # ten changes within one delay: more than the ring holds
        line.push(k * 1e-5, float(k))
    assert len(line._times) == 4
    seen = [line.at(t, 1e-12) for t in (0.5e-3, 1.0e-3, 1.015e-3, 1.025e-3, 1.2e-3)]
    assert seen == [0.0, 0.0, 1.0, 2.0, 9.0]  # the first three kept, the newest gets the last
    assert line.next_change() == math.inf


def test_reset_and_initial_position():
    plant = Plant(PAPER, y0=0.05)
    assert plant.y == 0.05 and plant.v == 0.0
    assert plant.acc() == pytest.approx(0.0, abs=1e-9)  # starts at rest, spring balanced
    plant.advance(3.0, 0.05)
    plant.reset(-0.02)
    assert (plant.y, plant.v, plant.time, plant.xv) == (-0.02, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="stroke"):
        plant.reset(0.2)
    with pytest.raises(ValueError, match="duration"):
        plant.advance(0.0, -1e-3)


def test_input_clipped_to_valve_range():
    a, b = Plant(PAPER), Plant(PAPER)
    a.advance(24.0, 0.01)
    b.advance(100.0, 0.01)
    assert (a.y, a.v, a.PL) == (b.y, b.v, b.PL)


def test_derived_constants_match_errata():
    assert PAPER.a1() == pytest.approx(7135, rel=1e-3)
    assert PAPER.a2() == pytest.approx(6.0)
    assert PAPER.b0(0.0, 1.0) == pytest.approx(1606, rel=1e-3)
    assert PAPER.A * PAPER.Ps == pytest.approx(4082, rel=1e-3)
    # b0 depends on sgn(u)·PL and is floored at 5 % of Ps
    assert PAPER.b0(5e6, 1.0) < PAPER.b0(0.0, 1.0) < PAPER.b0(5e6, -1.0)
    assert PAPER.b0(2 * PAPER.Ps, 1.0) == pytest.approx(PAPER.b0(0.95 * PAPER.Ps, 1.0))
    assert PAPER.b0(2 * PAPER.Ps, 1.0) > 0
    assert (PAPER.y_min, PAPER.y_max) == (-0.125, 0.125)
