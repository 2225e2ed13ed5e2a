"""What `rig tune` searches: a few dimensions per controller, mapped onto the full gain set.

The sliding-mode gains come in families that must scale together (every pole of the surface
and of the reaching law by λ, k1 by λ², the SMC's z1 gain by λ³: the bench set's own recipe,
data/gains/bench.toml), so the search is over λ and the terms that are free of it, not over
ten independent gains of which most combinations are unstable. The shipped bench set is one
point of each space (`shipped_params`), enqueued as the study's first trial.
"""

from __future__ import annotations

from typing import Any

from rig.control.gains import resolve_gains

# controller -> dimension -> (low, high); every dimension is searched on a log scale.
SPACES: dict[str, dict[str, tuple[float, float]]] = {
    "absmc": {"lam": (0.1, 0.6), "h_ratio": (0.3, 3.0), "beta": (0.02, 2.0),
              "phi": (0.1, 2.0), "gamma": (10.0, 2.0e4)},
    "smc": {"lam": (0.1, 0.5), "kz1_ratio": (0.3, 3.0), "kz3_ratio": (0.3, 3.0),
            "k_sw": (1.0, 200.0), "phi": (0.1, 2.0)},
    "pid": {"kp": (20.0, 2000.0), "ki": (1.0, 5000.0), "kd": (0.01, 10.0)},
}
# The paper's surface and reaching-law poles at λ = 1 (data/gains/paper.toml).
PAPER = {"c1": 300.0, "c2": 400.0, "k1": 80.0, "k2": 60.0, "h": 200.0, "k_z1": 3000.0,
         "k_z3": 1000.0}


def _surface(lam: float) -> dict[str, float]:
    return {"c1": PAPER["c1"] * lam, "c2": PAPER["c2"] * lam, "k1": PAPER["k1"] * lam**2,
            "k2": PAPER["k2"] * lam}


def gains_from_params(controller: str, params: dict[str, float]) -> dict[str, float]:
    """The overrides a candidate puts on top of the bench set (the rest: F_max, b0_floor)."""
    p = params
    if controller == "absmc":
        lam = p["lam"]
        return {**_surface(lam), "h": PAPER["h"] * lam * p["h_ratio"], "beta": p["beta"],
                "phi": p["phi"], "gamma": p["gamma"]}
    if controller == "smc":
        lam = p["lam"]
        return {**_surface(lam), "k_z1": PAPER["k_z1"] * lam**3 * p["kz1_ratio"],
                "k_z3": PAPER["k_z3"] * lam * p["kz3_ratio"], "k_sw": p["k_sw"],
                "phi": p["phi"]}
    return {"kp": p["kp"], "ki": p["ki"], "kd": p["kd"]}


def fixed_gains(controller: str, model: Any) -> dict[str, int]:
    """What every candidate has, whatever the sampler says: the sliding-mode laws invert the
    valve of a controllers' model that has one (`rig.control.valve`; an --model plant.toml
    from `rig identify` does), so that the gains are tuned, and their margins probed, with it."""
    if controller != "pid" and model.valve_bw_hz > 0.0 and model.valve_zeta <= 1.0:
        return {"valve_inverse": 1}
    return {}


def shipped_params(controller: str, gain_set: str = "bench") -> dict[str, float]:
    """The point of the space that reproduces a shipped set (clipped into the space)."""
    g = resolve_gains(controller, gain_set)
    if controller == "absmc":
        lam = g["c1"] / PAPER["c1"]
        point = {"lam": lam, "h_ratio": g["h"] / (PAPER["h"] * lam), "beta": g["beta"],
                 "phi": g["phi"], "gamma": g["gamma"]}
    elif controller == "smc":
        lam = g["c1"] / PAPER["c1"]
        point = {"lam": lam, "kz1_ratio": g["k_z1"] / (PAPER["k_z1"] * lam**3),
                 "kz3_ratio": g["k_z3"] / (PAPER["k_z3"] * lam), "k_sw": g["k_sw"],
                 "phi": g["phi"]}
    else:
        point = {k: g[k] for k in ("kp", "ki", "kd")}
    space = SPACES[controller]
    return {k: min(max(v, space[k][0]), space[k][1]) for k, v in point.items()}


def suggest(trial: Any, controller: str) -> dict[str, float]:
    """Sample one candidate's dimensions from an optuna trial."""
    return {name: trial.suggest_float(name, lo, hi, log=True)
            for name, (lo, hi) in SPACES[controller].items()}
