"""Paper eq 34 and the step indices against values worked out by hand."""

import itertools
import math

import numpy as np
import pytest

from rig.metrics import (
    MetricsError,
    RunMetrics,
    RunningIndices,
    RunningStep,
    acceleration_indices,
    step_metrics,
    tracking_indices,
)


def test_eq34_on_a_hand_computed_error():
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    ref = np.zeros(5)
    # e = ref − y = [1, −2, 3, −4, 0] mm; |e| = [1, 2, 3, 4, 0], mean 2, population std √2.
    y = np.array([-1.0, 2.0, -3.0, 4.0, 0.0]) * 1e-3
    out = tracking_indices(t, ref, y)
    assert out["M_e_mm"] == pytest.approx(4.0)
    assert out["mu_e_mm"] == pytest.approx(2.0)
    assert out["sigma_e_mm"] == pytest.approx(math.sqrt(2.0))
    assert out["window_s"] == (0.0, 0.4)


def test_sigma_is_the_deviation_of_abs_error_not_of_error():
    # A symmetric square error ±1 mm: std(e) = 1 mm but |e| is constant, so σ_e = 0 (ERRATA).
    t = np.arange(8) * 0.1
    e = np.array([1, -1] * 4) * 1e-3
    out = tracking_indices(t, e, np.zeros(8))
    assert out["sigma_e_mm"] == pytest.approx(0.0, abs=1e-12)
    assert out["mu_e_mm"] == pytest.approx(1.0)


def test_window_selects_the_samples_scored():
    t = np.arange(10) * 0.5  # 0 … 4.5 s
    e = np.where(t < 2.0, 10e-3, 1e-3)  # large transient, small afterwards
    out = tracking_indices(t, e, np.zeros(10), window=(2.0, 4.0))
    assert out["M_e_mm"] == pytest.approx(1.0)
    assert out["window_s"] == (2.0, 4.0)
    with pytest.raises(MetricsError):
        tracking_indices(t, e, np.zeros(10), window=(20.0, 30.0))
    with pytest.raises(MetricsError):
        tracking_indices(t, e[:5], np.zeros(10))


def test_acceleration_indices_are_in_si():
    t = np.array([0.0, 1.0, 2.0])
    out = acceleration_indices(t, np.array([1.0, 2.0, 3.0]), np.array([1.5, 2.0, 2.0]))
    # |e| = [0.5, 0, 1]: max 1, mean 0.5, std sqrt(((0)^2 + 0.5^2 + 0.5^2)/3)
    assert out["M_e_m_s2"] == pytest.approx(1.0)
    assert out["mu_e_m_s2"] == pytest.approx(0.5)
    assert out["sigma_e_m_s2"] == pytest.approx(math.sqrt(0.5 / 3.0))


def test_step_metrics_on_a_hand_built_response():
    # Step 0 -> 10 mm at t = 1 s. Response: 0 before, 11 mm (10 % overshoot) at 1.5 s,
    # 10.3 mm (outside the 2 % band of 0.2 mm) at 2.0 s, then 10.1 mm from 2.5 s on.
    t = np.arange(0.0, 5.01, 0.5)
    y = np.array([0, 0, 0, 11, 10.3, 10.1, 10.1, 10.1, 10.1, 10.1, 10.1]) * 1e-3
    out = step_metrics(t, y, y_initial=0.0, y_final=0.01, t_step=1.0, steady_state_s=1.0)
    assert out["overshoot_pct"] == pytest.approx(10.0)
    assert out["settling_time_s"] == pytest.approx(1.5)  # last outside at 2.0 s -> settled 2.5 s
    assert out["steady_state_error_mm"] == pytest.approx(0.1)


def test_step_metrics_downward_step_and_unsettled_response():
    t = np.linspace(0.0, 1.0, 11)
    y = np.linspace(0.0, -0.005, 11)  # ramps towards −10 mm but never arrives
    out = step_metrics(t, y, y_initial=0.0, y_final=-0.01)
    assert out["settling_time_s"] == math.inf
    assert out["overshoot_pct"] == 0.0
    with pytest.raises(MetricsError):
        step_metrics(t, y, y_initial=0.0, y_final=0.0)


# --- running indices: the batch results on a record fed in chunks ----------------------------


def _chunks(n: int, seed: int, first: int = 1) -> list[slice]:
    """8 random chunks of range(n), the first cut at or after `first`."""
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.choice(np.arange(first, n), 7, replace=False))
    return [slice(a, b) for a, b in itertools.pairwise([0, *cuts.tolist(), n])]


def test_running_indices_equal_the_batch_ones_whatever_the_chunking():
    t = np.arange(20_000) * 1e-3
    rng = np.random.default_rng(1)
    ref = 0.06 * np.sin(2 * np.pi * t)
    y = ref - 1e-3 * np.sin(7 * t) - 2e-4 * rng.standard_normal(t.size) + 3e-3
    want = tracking_indices(t, ref, y)
    for seed in range(3):
        running = RunningIndices()
        for part in _chunks(t.size, seed):
            running.add(t[part], ref[part] - y[part])
        peak, mean, sd, span = running.indices()
        assert peak * 1e3 == want["M_e_mm"]
        assert mean * 1e3 == pytest.approx(want["mu_e_mm"], rel=1e-12)
        assert sd * 1e3 == pytest.approx(want["sigma_e_mm"], rel=1e-9)
        assert span == want["window_s"]
    with pytest.raises(MetricsError, match="no samples"):
        RunningIndices().indices()


def _step_response(t: np.ndarray, t_step: float, final: float) -> tuple[np.ndarray, np.ndarray]:
    xd = np.where(t < t_step, 0.0, final * (1.0 - np.exp(-np.clip(t - t_step, 0, None) * 20)))
    xd[t >= t_step + 3.0] = final  # settled: the prefiltered step stops creeping
    tau = np.clip(t - t_step, 0.0, None)
    y = final * (1.0 - np.exp(-3.0 * tau) * np.cos(9.0 * tau)) * (t >= t_step)
    return xd, y


@pytest.mark.parametrize("final", [0.05, -0.03])
def test_running_step_equals_step_metrics_whatever_the_chunking(final):
    t = np.arange(12_000) * 1e-3
    t_step = 0.5
    xd, y = _step_response(t, t_step, final)
    i_step = int(np.searchsorted(t, t_step))
    want = step_metrics(t, y, y_initial=float(xd[i_step]), y_final=float(xd[-1]), t_step=t_step)
    assert 0 < want["settling_time_s"] < 5 and want["overshoot_pct"] > 1
    for seed in range(3):
        running = RunningStep(t_step)
        for part in _chunks(t.size, seed + 10, first=3600):  # cut once the step settled
            running.add(t[part], xd[part], y[part])
        got = running.result()
        assert got["settling_time_s"] == pytest.approx(want["settling_time_s"], abs=1e-12)
        assert got["overshoot_pct"] == pytest.approx(want["overshoot_pct"], rel=1e-12)
        assert got["steady_state_error_mm"] == pytest.approx(
            want["steady_state_error_mm"], rel=1e-9)
        assert got["window_s"] == want["window_s"]


def test_running_step_refuses_a_reference_that_still_moved():
    t = np.arange(4000) * 1e-3
    running = RunningStep(0.5)
    running.add(t[:2000], 0.01 * t[:2000], 0.01 * t[:2000])  # a ramp, not a step
    running.add(t[2000:], 0.01 * t[2000:], 0.01 * t[2000:])
    with pytest.raises(MetricsError, match="still moved"):
        running.result()


def test_run_metrics_scores_a_run_that_stopped_before_the_window_on_its_last_sample():
    t = np.arange(100) * 1e-3
    xd, y = np.zeros(100), np.full(100, 2e-3)
    y[-1] = 1e-3
    scored = RunMetrics(start_s=5.0)
    scored.add(t, xd, y, xd, xd, (t > 0.05).astype(float))
    m = scored.result()
    want = tracking_indices(t, xd, y, window=(float(t[-1]), float(t[-1])))
    assert m["M_e_mm"] == pytest.approx(want["M_e_mm"]) == pytest.approx(1.0)
    assert m["window_s"] == [t[-1], t[-1]]
    assert scored.saturated == 49 and scored.saturated_fraction == 0.49
