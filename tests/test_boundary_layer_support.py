"""A loop unstable inside its sliding-mode boundary layer, for the margins' and tuner's tests.

The SMC that `rig tune` chose on tools/identify_tune.py's fourth plant (nine values changed from
the bench plant at once), on that plant: inside the layer its switching term is a gain
k_sw/φ ≈ 320 /s, and the loop linearised there is unstable at ~85 Hz. sat(σ/φ) bounds the
oscillation where σ leaves the layer, so it runs in the valve command while the piston moves
by a fraction of a micrometre. With φ doubled the gain inside halves and the loop is stable.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from rig.config import load_rig
from rig.margins.probe import emulator_plant, lockstep_rig, plant_toml

FOURTH = {"m": 176.0, "beta_e": 4.2e8, "B": 3600.0, "Ct": 0.0, "K": 2.0e4, "coulomb": 300.0,
          "ksv": 1.02e-5, "valve_bw_hz": 70.0, "valve_zeta": 0.9, "delay_s": 6.0e-4}
# (c1, c2, k1, k2, k_z1, k_z3 at λ = 0.157 of the space's recipe; rig.tune.space)
SMC = {"c1": 47.2, "c2": 63.0, "k1": 1.98, "k2": 9.44, "k_z1": 3.66, "k_z3": 252.5,
       "k_sw": 61.6, "phi": 0.193, "valve_inverse": 1}
SMC_WIDER_LAYER = {**SMC, "phi": 2.0 * SMC["phi"]}
# the same SMC as a point of rig tune's space (rig.tune.space.gains_from_params)
SMC_PARAMS = {"lam": 47.2 / 300.0, "kz1_ratio": 3.66 / (3000.0 * (47.2 / 300.0) ** 3),
              "kz3_ratio": 252.5 / (1000.0 * 47.2 / 300.0), "k_sw": 61.6, "phi": 0.193}


def fourth_plant():
    return dataclasses.replace(emulator_plant(load_rig(None)), name="fourth", **FOURTH)


def fourth_rig(folder: Path, channel: str):
    """The embedded rig emulating the fourth plant, its controllers believing that plant."""
    path = folder / "fourth.toml"
    path.write_text(plant_toml(fourth_plant()))
    return dataclasses.replace(lockstep_rig(load_rig(None), path, channel),
                               model_plant=str(path)), path
