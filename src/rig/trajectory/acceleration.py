"""Acceleration records turned into displacement commands, the way shaking tables do it.

A table is driven in displacement, but the paper's stochastic and El Centro tests are specified
in acceleration.  The record is resampled to 1 kHz, padded, band-limited and integrated twice in
the frequency domain with a zero-phase Butterworth high-pass that removes the drift a plain double
integration produces (numpy FFT only, no scipy at run time).  A C3 window ramps the command in
over the lead-in and out over the tail, so xd … x⃛d start and end at rest.  The result is scaled
in amplitude (or replayed faster, "time" fit, which keeps the acceleration peak) so that its peak
displacement fits the stroke.  The displacement, velocity, acceleration and jerk on the 1 kHz grid
come from the same spectrum, and a septic Hermite interpolant through all four makes sample(t)
C3 with derivatives that are exact derivatives of xd.
"""

from __future__ import annotations

import csv
import io
import math
from array import array
from importlib import resources

import numpy as np

from rig.trajectory.base import Sample, TrajectoryConfigError, product

EL_CENTRO_RESOURCE = "el-centro-1940-ns.csv"
Motion = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # a signal and 3 derivatives

# Solves for the upper four coefficients of a degree-7 polynomial on τ ∈ [0, 1] from the value and
# first three derivatives it must reach at τ = 1.
_HERMITE_UPPER = np.linalg.inv(
    np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            [4.0, 5.0, 6.0, 7.0],
            [12.0, 20.0, 30.0, 42.0],
            [24.0, 60.0, 120.0, 210.0],
        ]
    )
)


def load_el_centro() -> tuple[np.ndarray, np.ndarray]:
    """The El Centro 1940 N-S record shipped as package data: (t [s], ground acceleration [m/s²]).

    The provenance header (lines starting with '#') is skipped; values are used as recorded, the
    PGA is −3.126556 m/s² at t = 2.02 s.
    """
    text = resources.files("rig").joinpath("data", EL_CENTRO_RESOURCE).read_text("utf-8")
    rows = [line for line in text.splitlines() if line and not line.startswith("#")]
    reader = csv.DictReader(io.StringIO("\n".join(rows)))
    t: list[float] = []
    a: list[float] = []
    for row in reader:
        t.append(float(row["t_s"]))
        a.append(float(row["accel_m_s2"]))
    return np.asarray(t), np.asarray(a)


def band_limited_noise(
    duration_s: float, f_low_hz: float, f_high_hz: float, seed: int, fs_hz: float = 1000.0
) -> np.ndarray:
    """Seeded Gaussian-like noise with a flat spectrum on [f_low, f_high] and nothing outside.

    Random phases on equal-magnitude bins; the series is normalised to a peak of 1.
    """
    n = round(duration_s * fs_hz)
    rng = np.random.default_rng(seed)
    f = np.fft.rfftfreq(n, 1.0 / fs_hz)
    band = (f >= f_low_hz) & (f <= f_high_hz)
    spec = np.zeros(f.size, dtype=complex)
    spec[band] = np.exp(2j * np.pi * rng.random(int(band.sum())))
    x = np.fft.irfft(spec, n)
    return x / np.max(np.abs(x))


def _smoothstep7(tau: np.ndarray) -> tuple[np.ndarray, ...]:
    """Vectorised C3 smoothstep on τ (clipped to [0, 1]) and its τ-derivatives."""
    tau = np.clip(tau, 0.0, 1.0)
    q = tau * (1.0 - tau)
    s0 = tau**4 * (35.0 - 84.0 * tau + 70.0 * tau**2 - 20.0 * tau**3)
    s1 = 140.0 * q**3
    s2 = 420.0 * q**2 * (1.0 - 2.0 * tau)
    s3 = 840.0 * q * (1.0 - 5.0 * tau + 5.0 * tau**2)
    return s0, s1, s2, s3


def _window(n: int, fs_hz: float, lead_s: float, tail_s: float) -> Motion:
    """Product of a C3 ramp-in over the lead and a C3 ramp-out over the tail, with derivatives."""
    t = np.arange(n) / fs_hz
    end = (n - 1) / fs_hz
    r0, r1, r2, r3 = _smoothstep7(t / lead_s)
    r1, r2, r3 = r1 / lead_s, r2 / lead_s**2, r3 / lead_s**3
    g0, g1, g2, g3 = _smoothstep7((end - t) / tail_s)
    g1, g2, g3 = -g1 / tail_s, g2 / tail_s**2, -g3 / tail_s**3
    return product((r0, r1, r2, r3), (g0, g1, g2, g3))


def _on_grid(t_s: np.ndarray, accel_m_s2: np.ndarray, fs_hz: float, lead_s: float,
             tail_s: float) -> np.ndarray:
    """The record resampled onto the output grid, with lead_s and tail_s of zeros around it.

    Linear interpolation's images are removed by the low-pass of _band_limited_motion.
    """
    t_s = np.asarray(t_s, dtype=float)
    accel_m_s2 = np.asarray(accel_m_s2, dtype=float)
    lead_n = round(lead_s * fs_hz)
    tail_n = round(tail_s * fs_hz)
    rec_n = math.floor((t_s[-1] - t_s[0]) * fs_hz + 1e-9) + 1
    grid = t_s[0] + np.arange(rec_n) / fs_hz
    return np.concatenate([np.zeros(lead_n), np.interp(grid, t_s, accel_m_s2), np.zeros(tail_n)])


def _band_limited_motion(a: np.ndarray, fs_hz: float, highpass_hz: float,
                         lowpass_hz: float | None, filter_order: int) -> Motion:
    """Displacement, velocity, acceleration and jerk of `a` through zero-phase Butterworth-
    magnitude high- (and optionally low-) pass filters, integrated twice in the frequency domain.

    The FFT is twice the signal's length so the filters' circular wrap lands in discarded padding.
    """
    n = a.size
    nfft = 2 * n
    f = np.fft.rfftfreq(nfft, 1.0 / fs_hz)
    w = 2.0 * np.pi * f
    gain = np.zeros_like(f)
    pos = f > 0.0
    gain[pos] = 1.0 / np.sqrt(1.0 + (highpass_hz / f[pos]) ** (2 * filter_order))
    if lowpass_hz is not None:
        gain /= np.sqrt(1.0 + (f / lowpass_hz) ** (2 * filter_order))
    acc_spec = np.fft.rfft(a, nfft) * gain
    disp_spec = np.zeros_like(acc_spec)
    disp_spec[pos] = -acc_spec[pos] / w[pos] ** 2
    d = np.fft.irfft(disp_spec, nfft)[:n]
    v = np.fft.irfft(1j * w * disp_spec, nfft)[:n]
    acc = np.fft.irfft(acc_spec, nfft)[:n]
    j = np.fft.irfft(1j * w * acc_spec, nfft)[:n]
    return d, v, acc, j


def _fit_stroke(d: np.ndarray, v: np.ndarray, acc: np.ndarray, j: np.ndarray,
                max_displacement_m: float, fit: str) -> tuple[Motion, float, float]:
    """The motion fitted into ±max_displacement_m, with the amplitude scale and the time scale
    used (both 1 if it already fits): fit = "amplitude" scales everything down, fit = "time"
    replays faster, which keeps the acceleration and divides the displacement by the square."""
    peak = float(np.max(np.abs(d)))
    if peak <= max_displacement_m:
        return (d, v, acc, j), 1.0, 1.0
    ratio = max_displacement_m / peak
    if fit == "amplitude":
        return (d * ratio, v * ratio, acc * ratio, j * ratio), ratio, 1.0
    s = 1.0 / math.sqrt(ratio)
    return (d / (s * s), v / s, acc, j * s), 1.0, s


class AccelerationReference:
    """Displacement command whose second derivative reproduces a band-limited acceleration record.

    Attributes after construction: `scale` (amplitude factor applied to fit the stroke, 1 if none),
    `time_scale` (replay speed-up factor, 1 unless fit = "time"), `peak_displacement_m`,
    `peak_acceleration_m_s2` (after `target_peak_m_s2` normalisation, if given, and the fit),
    `duration_s` (lead-in + record + tail, replayed time).
    """

    quantity = "acceleration"

    def __init__(
        self,
        kind: str,
        t_s: np.ndarray,
        accel_m_s2: np.ndarray,
        *,
        highpass_hz: float,
        lowpass_hz: float | None = None,
        max_displacement_m: float,
        fit: str = "amplitude",
        lead_s: float = 1.0,
        tail_s: float = 2.0,
        offset_m: float = 0.0,
        target_peak_m_s2: float | None = None,
        fs_hz: float = 1000.0,
        filter_order: int = 4,
    ) -> None:
        if fit not in ("amplitude", "time"):
            raise TrajectoryConfigError(f"fit: must be 'amplitude' or 'time', got {fit!r}")
        self.kind = kind
        a = _on_grid(t_s, accel_m_s2, fs_hz, lead_s, tail_s)
        n = a.size
        motion = _band_limited_motion(a, fs_hz, highpass_hz, lowpass_hz, filter_order)
        # The window times the motion, by the product rule: command and derivatives agree.
        d, v, acc, j = product(_window(n, fs_hz, lead_s, tail_s), motion)
        if target_peak_m_s2 is not None:
            # Normalise the acceleration that will really be commanded, after filters and window.
            k = target_peak_m_s2 / float(np.max(np.abs(acc)))
            d, v, acc, j = d * k, v * k, acc * k, j * k
        (d, v, acc, j), self.scale, self.time_scale = _fit_stroke(
            d, v, acc, j, max_displacement_m, fit)
        self.peak_displacement_m = float(np.max(np.abs(d)))
        self.peak_acceleration_m_s2 = float(np.max(np.abs(acc)))
        self.offset_m = offset_m
        h = 1.0 / (fs_hz * self.time_scale)
        self._h = h
        self._n = n
        self.duration_s = (n - 1) * h
        self._coef = _septic_coefficients(d + offset_m, v, acc, j, h)

    def sample(self, t: float) -> Sample:
        if t <= 0.0:
            k, tau = 0, 0.0
        else:
            x = t / self._h
            k = int(x)
            if k >= self._n - 1:
                k, tau = self._n - 2, 1.0
            else:
                tau = x - k
        c = self._coef
        i = 8 * k
        c0, c1, c2, c3, c4, c5, c6, c7 = (
            c[i], c[i + 1], c[i + 2], c[i + 3], c[i + 4], c[i + 5], c[i + 6], c[i + 7]
        )  # fmt: skip
        h = self._h
        # Horner in τ for the polynomial and its first three τ-derivatives.
        q0 = c4 + tau * (c5 + tau * (c6 + tau * c7))
        q1 = 4.0 * c4 + tau * (5.0 * c5 + tau * (6.0 * c6 + tau * 7.0 * c7))
        q2 = 12.0 * c4 + tau * (20.0 * c5 + tau * (30.0 * c6 + tau * 42.0 * c7))
        q3 = 24.0 * c4 + tau * (60.0 * c5 + tau * (120.0 * c6 + tau * 210.0 * c7))
        p0 = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * q0)))
        p1 = c1 + tau * (2.0 * c2 + tau * (3.0 * c3 + tau * q1))
        p2 = 2.0 * c2 + tau * (6.0 * c3 + tau * q2)
        p3 = 6.0 * c3 + tau * q3
        return p0, p1 / h, p2 / (h * h), p3 / (h * h * h)


def _septic_coefficients(
    d: np.ndarray, v: np.ndarray, a: np.ndarray, j: np.ndarray, h: float
) -> array:
    """Per-interval coefficients (in τ = (t − tₖ)/h) of the C3 septic Hermite through d, v, a, j."""
    left = np.stack([d[:-1], v[:-1] * h, a[:-1] * h * h / 2.0, j[:-1] * h**3 / 6.0], axis=1)
    c0, c1, c2, c3 = left.T
    rhs = np.stack(
        [
            d[1:] - (c0 + c1 + c2 + c3),
            v[1:] * h - (c1 + 2.0 * c2 + 3.0 * c3),
            a[1:] * h * h - (2.0 * c2 + 6.0 * c3),
            j[1:] * h**3 - 6.0 * c3,
        ],
        axis=1,
    )
    upper = rhs @ _HERMITE_UPPER.T
    return array("d", np.concatenate([left, upper], axis=1).ravel().tolist())


def stochastic_reference(
    *,
    amplitude_m_s2: float,
    f_low_hz: float,
    f_high_hz: float,
    duration_s: float,
    seed: int,
    taper_s: float = 0.25,
    **shaping: object,
) -> AccelerationReference:
    """The paper's stochastic test: band-limited noise whose commanded PEAK acceleration is
    `amplitude_m_s2` (the paper says "amplitude"; peak is what limits the bench), unless the
    stroke fit has to lower it (then `scale` < 1)."""
    fs = 1000.0
    a = band_limited_noise(duration_s, f_low_hz, f_high_hz, seed, fs)
    # Ease the noise in and out so the record itself starts and ends at zero acceleration.
    a = a * _window(a.size, fs, taper_s, taper_s)[0]
    t = np.arange(a.size) / fs
    return AccelerationReference(
        "stochastic", t, a, target_peak_m_s2=amplitude_m_s2, fs_hz=fs, **shaping
    )


def el_centro_reference(*, accel_scale: float = 1.0, **shaping: object) -> AccelerationReference:
    """El Centro 1940 N-S, times `accel_scale`, shaped into a displacement command."""
    t, a = load_el_centro()
    return AccelerationReference("el-centro", t, a * accel_scale, **shaping)
