"""What the summary does not say, read from a recorded run's cycles.npy (batch numpy).

- `control_effort`: the valve voltage's rms and its content above HF_CUTOFF_HZ. A limit cycle
  (ERRATA point 1: high gains with a dead time) shows as a large, narrow-band high-frequency
  component of u while the position error can stay small — the plant filters it — so the
  position indices alone cannot tell a stable loop from an oscillating one.
- `disturbance_estimate`: the ABSMC's F̂ [m/s³] against the lumped uncertainty of ERRATA eq 5.
  Two references: the load-force part the brief names, F_load = −ḟ/m − 4·A·βe·Ct·PL/(m·Vt) with
  the emulated plant's parameters, and the whole mismatch the controller actually sees,
  F_lumped = ẋ3 + a1·x2 + a2·x3 − b0(PL, sgn u)·u with the controller's model and its states;
  unsaturated, σ' = F − F̂ − h(σ + β·sat(σ/φ)), so F̂ follows the latter.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rig.control.base import ModelTerms

HF_CUTOFF_HZ = 20.0  # well above the references' harmonics, below the limit cycles (35-120 Hz)
PEAK_BAND_HZ = 3.0  # a limit cycle concentrates its HF power within this of the peak
LIMIT_CYCLE_HF_RMS_V = 1.0  # HF rms of u above which the loop is oscillating, not just noisy
LIMIT_CYCLE_PEAK_FRACTION = 0.5  # share of the HF power within PEAK_BAND_HZ of the peak
SMOOTH_S = 0.010  # the load cell (AUX frame) updates every 10 ms: derivatives over 10 ms


def _scored(cycles: np.ndarray, start_s: float) -> np.ndarray:
    return cycles[cycles["t"] >= start_s]


def control_effort(cycles: np.ndarray, start_s: float, period_s: float) -> dict[str, Any]:
    """u rms, peak, HF rms, HF peak frequency and narrowness, and the limit-cycle verdict."""
    c = _scored(cycles, start_s)
    u = np.asarray(c["u"], dtype=float)
    if u.size < 64:
        return {"samples": int(u.size)}
    power = np.abs(np.fft.rfft(u - u.mean())) ** 2
    freq = np.fft.rfftfreq(u.size, period_s)
    hf = freq > HF_CUTOFF_HZ
    hf_power = float(power[hf].sum())
    # Parseval: the rms of the HF part of u from its one-sided spectrum.
    hf_rms = math.sqrt(2.0 * hf_power) / u.size
    peak = float(freq[hf][int(np.argmax(power[hf]))])
    near = hf & (np.abs(freq - peak) <= PEAK_BAND_HZ)
    fraction = float(power[near].sum() / hf_power) if hf_power > 0.0 else 0.0
    du = np.diff(u)
    return {
        "samples": int(u.size),
        "u_rms_V": float(np.sqrt(np.mean(u * u))),
        "u_peak_V": float(np.max(np.abs(u))),
        "du_rms_V": float(np.sqrt(np.mean(du * du))),
        "u_hf_rms_V": hf_rms,
        "u_hf_peak_hz": peak,
        "u_hf_peak_fraction": fraction,
        "limit_cycle": bool(hf_rms >= LIMIT_CYCLE_HF_RMS_V
                            and fraction >= LIMIT_CYCLE_PEAK_FRACTION),
    }


def _centred_difference(x: np.ndarray, half: int, period_s: float) -> np.ndarray:
    """(x[i+half] − x[i−half]) / (2·half·T), edges held: over 10 ms every AUX step is seen once."""
    d = np.empty_like(x)
    d[half:-half] = (x[2 * half:] - x[:-2 * half]) / (2 * half * period_s)
    d[:half] = d[half]
    d[-half:] = d[-half - 1]
    return d


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    kernel = np.ones(n) / n
    return np.convolve(x, kernel, mode="same")


def _compare(est: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """Correlation, least-squares gain g of est ≈ g·ref, and the rms of both."""
    e = est - est.mean()
    r = ref - ref.mean()
    denom = float(np.sqrt(np.sum(e * e) * np.sum(r * r)))
    return {
        "correlation": float(np.sum(e * r) / denom) if denom > 0.0 else 0.0,
        "gain": float(np.sum(est * ref) / np.sum(ref * ref)) if np.any(ref) else 0.0,
        "rms_estimate": float(np.sqrt(np.mean(est * est))),
        "rms_reference": float(np.sqrt(np.mean(ref * ref))),
    }


def disturbance_estimate(cycles: np.ndarray, start_s: float, period_s: float,
                         plant: Any, model: Any, b0_floor: float) -> dict[str, Any]:
    """F̂ against F_load (true load + leakage term) and F_lumped (everything F̂ compensates)."""
    half = max(1, round(SMOOTH_S / period_s / 2))
    f = np.asarray(cycles["f_load"], dtype=float)
    pl = np.asarray(cycles["PL"], dtype=float)
    f_dot = _centred_difference(np.nan_to_num(f), half, period_s)
    leak = 4.0 * plant.A * plant.beta_e * plant.Ct / (plant.m * plant.Vt)
    rate_term = -f_dot / plant.m
    leak_term = -leak * pl
    f_load = rate_term + leak_term
    terms = ModelTerms(model, b0_floor)
    x2 = np.asarray(cycles["x2"], dtype=float)
    x3 = np.asarray(cycles["x3"], dtype=float)
    u = np.asarray(cycles["u"], dtype=float)
    # ModelTerms.b0 (sgn u from the applied u, as the controller takes it from its numerator).
    b0 = terms.kb * np.sqrt(np.maximum(terms.Ps - np.where(u >= 0.0, 1.0, -1.0) * pl,
                                       terms.floor_pa))
    f_lumped = (_centred_difference(x3, half, period_s) + terms.a1 * x2 + terms.a2 * x3
                - b0 * u)
    n = 2 * half
    f_hat = _smooth(np.asarray(cycles["F_hat"], dtype=float), n)
    f_load = _smooth(f_load, n)
    f_lumped = _smooth(f_lumped, n)
    keep = (np.asarray(cycles["t"]) >= start_s)
    keep[:n] = False
    keep[-n:] = False
    if keep.sum() < 64:
        return {"samples": int(keep.sum())}
    f_hat, f_load, f_lumped = f_hat[keep], f_load[keep], f_lumped[keep]
    f_meas = f[keep]
    rate_term = _smooth(rate_term, n)[keep]
    leak_term = leak_term[keep]
    return {
        "samples": int(keep.sum()),
        "unit": "m/s³",
        "load_force_rms_N": float(np.sqrt(np.nanmean(f_meas * f_meas))),
        "load_force_peak_N": float(np.nanmax(np.abs(f_meas))),
        "load_rate_term_rms": float(np.sqrt(np.mean(rate_term * rate_term))),
        "leakage_term_rms": float(np.sqrt(np.mean(leak_term * leak_term))),
        "F_hat_mean": float(f_hat.mean()),
        "vs_load": _compare(f_hat, f_load),
        "vs_lumped": _compare(f_hat, f_lumped),
    }
