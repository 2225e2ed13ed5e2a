"""Paper eq 34 and the step indices against values worked out by hand."""

import math

import numpy as np
import pytest

from rig.metrics import MetricsError, acceleration_indices, step_metrics, tracking_indices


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
