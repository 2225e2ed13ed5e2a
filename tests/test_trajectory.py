"""References: analytic derivatives, ramp-in, acceleration records, configuration errors."""

import math

import numpy as np
import pytest

from rig.errors import RigError
from rig.trajectory import (
    KINDS,
    Reference,
    TrajectoryConfigError,
    load_el_centro,
    make_reference,
)
from rig.trajectory.acceleration import _fit_stroke, _on_grid
from rig.trajectory.base import product

# Short stochastic record so the whole module stays fast.
SMALL = {"stochastic": {"duration_s": 4.0}}


def _ref(kind):
    return make_reference(kind, **SMALL.get(kind, {}))


@pytest.mark.parametrize("kind", KINDS)
def test_derivatives_agree_with_finite_differences(kind):
    ref = _ref(kind)
    assert isinstance(ref, Reference)
    horizon = ref.duration_s or 3.0
    rng = np.random.default_rng(1)
    times = np.concatenate([rng.uniform(0.0, horizon, 200), [0.05, 0.3, 1.7]])
    h = 1e-6
    samples = np.array([ref.sample(float(t)) for t in times])
    ahead = np.array([ref.sample(float(t) + h) for t in times])
    behind = np.array([ref.sample(float(t) - h) for t in times])
    fd = (ahead[:, :3] - behind[:, :3]) / (2.0 * h)
    for order in range(3):
        scale = np.max(np.abs(samples[:, order + 1])) + 1e-12
        err = np.max(np.abs(fd[:, order] - samples[:, order + 1]))
        assert err <= 1e-5 * scale, (kind, order + 1, err, scale)
    assert all(type(x) is float for x in ref.sample(0.77))


@pytest.mark.parametrize("kind", KINDS)
def test_every_reference_starts_at_rest(kind):
    ref = _ref(kind)
    x0 = ref.sample(0.0)[0]
    for t in (-1.0, 0.0, 1e-4):
        xd, v, a, j = ref.sample(t)
        assert abs(xd - x0) < 1e-9 and abs(v) < 1e-4 and abs(a) < 2e-2 and abs(j) < 1.0
    # … and moves afterwards.
    assert max(abs(ref.sample(t)[1]) for t in np.linspace(0.5, 2.5, 50)) > 1e-3


def test_paper_sine_after_the_ramp_is_the_printed_signal():
    ref = make_reference("sine")  # 60 sin 2πt mm, ramp 0.5 s
    for t in (0.6, 1.234, 2.9):
        w = 2.0 * math.pi
        expected = (0.06 * math.sin(w * t), 0.06 * w * math.cos(w * t),
                    -0.06 * w**2 * math.sin(w * t), -0.06 * w**3 * math.cos(w * t))  # fmt: skip
        assert ref.sample(t) == pytest.approx(expected, rel=1e-12, abs=1e-12)
    raw = make_reference("sine", ramp_s=0.0)
    assert raw.sample(0.0)[1] == pytest.approx(0.06 * 2.0 * math.pi)  # the printed start


def test_multisine_and_quasi_sine_as_printed():
    ms = make_reference("multisine")
    t = 1.3
    assert ms.sample(t)[0] == pytest.approx(0.06 * math.sin(2 * math.pi * t)
                                            + 0.03 * math.sin(5 * math.pi * t))  # fmt: skip
    qs = make_reference("quasi-sine", ramp_s=0.0)
    for t in (0.013, 0.5):
        expected = 0.03 * math.atan(math.sin(20 * math.pi * t)) * (1 - math.exp(-6 * t))
        assert qs.sample(t)[0] == pytest.approx(expected, rel=1e-12)
    q1 = make_reference("quasi-sine-1hz", ramp_s=0.0)
    expected = 0.03 * math.atan(math.sin(2 * math.pi * 0.3)) * (1 - math.exp(-1.8))
    assert q1.sample(0.3)[0] == pytest.approx(expected, rel=1e-12)


def test_prefiltered_step_reaches_its_target_smoothly():
    ref = make_reference("step", amplitude_m=0.02, prefilter_hz=2.0, t_step_s=0.5, offset_m=0.01)
    assert ref.sample(0.4) == (0.01, 0.0, 0.0, 0.0)
    w = 4.0 * math.pi
    # 2 % settling of a 4-pole critically damped filter at ωτ ≈ 9.08.
    assert abs(ref.sample(0.5 + 9.1 / w)[0] - 0.03) < 0.02 * 0.02
    assert abs(ref.sample(0.5 + 9.0 / w)[0] - 0.03) > 0.02 * 0.02
    xs = [ref.sample(t)[0] for t in np.linspace(0.5, 5.0, 500)]
    assert max(xs) <= 0.03 + 1e-12  # no overshoot in the command
    assert ref.sample(10.0)[0] == pytest.approx(0.03, abs=1e-9)


def test_el_centro_record_pga_and_time():
    t, a = load_el_centro()
    assert t.size == 1559 and np.allclose(np.diff(t), 0.02)
    i = int(np.argmax(np.abs(a)))
    assert a[i] == pytest.approx(-3.126556, abs=1e-6)
    assert t[i] == pytest.approx(2.02)


def test_el_centro_command_reproduces_the_record_and_fits_the_stroke():
    ref = make_reference("el-centro", max_displacement_m=0.05)
    assert ref.quantity == "acceleration"
    assert ref.peak_displacement_m == pytest.approx(0.05)
    t, a = load_el_centro()
    lead = 1.0
    acc = np.array([ref.sample(lead + ti)[2] for ti in t]) / ref.scale
    # Band-limited (0.2–20 Hz) and scaled, it is still the record's waveform …
    assert np.corrcoef(acc, a)[0, 1] > 0.97
    # … and the table command ends at rest, with no drift.
    end = ref.duration_s
    assert max(abs(v) for v in ref.sample(end)) < 1e-5
    xs = np.array([ref.sample(x)[0] for x in np.linspace(0.0, end, 3000)])
    assert np.max(np.abs(xs)) <= 0.05 + 1e-9


def test_time_fit_keeps_the_acceleration_peak():
    amp = make_reference("el-centro", max_displacement_m=0.03)
    fast = make_reference("el-centro", max_displacement_m=0.03, fit="time")
    assert fast.peak_displacement_m == pytest.approx(0.03)
    assert fast.time_scale > 1.0 and fast.scale == 1.0
    assert fast.peak_acceleration_m_s2 == pytest.approx(amp.peak_acceleration_m_s2 / amp.scale)
    assert fast.duration_s == pytest.approx(amp.duration_s / fast.time_scale)


def test_record_is_resampled_between_lead_and_tail_of_zeros():
    t = np.array([0.0, 0.0015, 0.003])  # 1.5 ms samples onto a 1 ms grid
    a = _on_grid(t, np.array([1.0, 4.0, 1.0]), 1000.0, lead_s=0.002, tail_s=0.001)
    assert np.allclose(a, [0.0, 0.0, 1.0, 3.0, 3.0, 1.0, 0.0])


def test_product_rule_gives_the_derivatives_of_a_product_of_arrays():
    x = np.linspace(-1.0, 1.0, 7)
    f = (x**3, 3 * x**2, 6 * x, 6 + 0 * x)
    g = (np.sin(x), np.cos(x), -np.sin(x), -np.cos(x))
    h = product(f, g)  # x³ sin x, differentiated by hand (the records' window uses arrays)
    assert np.allclose(h[0], x**3 * np.sin(x))
    assert np.allclose(h[1], 3 * x**2 * np.sin(x) + x**3 * np.cos(x))
    assert np.allclose(h[2], 6 * x * np.sin(x) + 6 * x**2 * np.cos(x) - x**3 * np.sin(x))
    assert np.allclose(h[3], 6 * np.sin(x) + 18 * x * np.cos(x) - 9 * x**2 * np.sin(x)
                       - x**3 * np.cos(x))


def test_stroke_fit_scales_amplitude_or_time():
    t = np.linspace(0.0, 1.0, 11)
    motion = (0.2 * t, 0.2 + 0 * t, 0 * t + 3.0, 0 * t + 5.0)  # peak displacement 0.2 m
    same, scale, time_scale = _fit_stroke(*motion, 0.5, "amplitude")
    assert (scale, time_scale) == (1.0, 1.0) and same[0] is motion[0]
    (d, v, a, j), scale, time_scale = _fit_stroke(*motion, 0.05, "amplitude")
    assert (scale, time_scale) == (0.25, 1.0)
    assert np.allclose(d, 0.05 * t) and np.allclose(a, 0.75) and np.allclose(j, 1.25)
    (d, v, a, j), scale, time_scale = _fit_stroke(*motion, 0.05, "time")
    assert scale == 1.0 and time_scale == pytest.approx(2.0)  # 4x less stroke: twice as fast
    assert np.allclose(d, 0.05 * t) and np.allclose(v, 0.1) and a is motion[2]
    assert np.allclose(j, 10.0)


def test_stochastic_is_seeded_band_limited_with_stated_peak():
    a = make_reference("stochastic", duration_s=4.0, seed=3)
    b = make_reference("stochastic", duration_s=4.0, seed=3)
    c = make_reference("stochastic", duration_s=4.0, seed=4)
    assert a.sample(2.0) == b.sample(2.0) and a.sample(2.0) != c.sample(2.0)
    t = np.arange(0.0, a.duration_s, 1e-3)
    acc = np.array([a.sample(x)[2] for x in t])
    assert np.max(np.abs(acc)) == pytest.approx(5.0, rel=1e-3)  # peak, not rms
    spec = np.abs(np.fft.rfft(acc)) ** 2
    f = np.fft.rfftfreq(acc.size, 1e-3)
    in_band = spec[(f >= 0.8) & (f <= 32.0)].sum()
    assert in_band / spec.sum() > 0.97


@pytest.mark.parametrize(
    ("kind", "params", "key"),
    [
        ("sine", {"amplitude": 0.1}, "amplitude"),
        ("sine", {"frequency_hz": -1.0}, "frequency_hz"),
        ("sine", {"frequency_hz": "fast"}, "frequency_hz"),
        ("multisine", {"amplitudes_m": [0.01], "frequencies_hz": [1.0, 2.0]}, "amplitudes_m"),
        ("step", {"prefilter_hz": 0.0}, "prefilter_hz"),
        ("stochastic", {"seed": 1.5}, "seed"),
        ("stochastic", {"f_low_hz": 10.0, "f_high_hz": 5.0}, "f_high_hz"),
        ("el-centro", {"fit": "both"}, "fit"),
        ("ramp", {}, "kind"),
    ],
)
def test_bad_parameters_name_the_key(kind, params, key):
    with pytest.raises(TrajectoryConfigError, match=key) as info:
        make_reference(kind, **params)
    assert "\n" not in str(info.value)
    assert isinstance(info.value, RigError)
