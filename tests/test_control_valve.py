"""The sliding-mode laws' inverse of the model's servo valve (rig.control.valve): what it does
to a held voltage, to the spool's lag on the project's plant, and when it is absent."""

import dataclasses
import importlib.resources
import math

import numpy as np
import pytest

from rig.control import ControlConfigError, make_controller
from rig.control.gains import resolve_gains
from rig.control.valve import SPAN, ValveInverse
from rig.plant import Plant, load_plant

DT = 1e-3
SLOW_VALVE = dataclasses.replace(load_plant("bench"), valve_bw_hz=80.0, delay_s=0.0)


def _phase_lag_deg(x: np.ndarray, t: np.ndarray, f_hz: float) -> float:
    """The lag of x behind sin(2πft), from a least-squares fit of sin and cos."""
    basis = np.column_stack([np.sin(2 * math.pi * f_hz * t), np.cos(2 * math.pi * f_hz * t)])
    (s, c), *_ = np.linalg.lstsq(basis, x, rcond=None)
    return -math.degrees(math.atan2(c, s))


def _spool_lag(inverse: ValveInverse | None, f_hz: float = 30.0) -> float:
    """The spool's lag behind a 1 V sine command, one command per 1 ms cycle."""
    plant = Plant(SLOW_VALVE, dt=1e-4)
    n = 1000
    t, xv = np.arange(n) * DT, np.zeros(n)
    for k in range(n):
        u = math.sin(2 * math.pi * f_hz * t[k])
        plant.advance(u if inverse is None else inverse.shape(u, DT), DT)
        xv[k] = plant.xv
    # the zero-order hold's half period is in both; the fit skips the start-up
    return _phase_lag_deg(xv[200:], t[200:] + DT, f_hz)


def test_a_held_voltage_passes_unchanged():
    inverse = ValveInverse(80.0, 0.7)
    out = [inverse.shape(2.5, DT) for _ in range(200)]
    assert out[-1] == pytest.approx(2.5, rel=1e-9)
    assert max(abs(u) for u in out) < 2.5 * SPAN**2  # the most it can lift a step


def test_the_inverse_takes_most_of_the_spools_lag_out():
    plain, inverted = _spool_lag(None), _spool_lag(ValveInverse(80.0, 0.7))
    assert plain > 25.0  # an 80 Hz, ζ 0.7 spool at 30 Hz, plus half a period of hold
    assert inverted < 0.5 * plain


def test_reset_forgets_the_history():
    inverse = ValveInverse(100.0, 0.7)
    first = inverse.shape(1.0, DT)
    for _ in range(5):
        inverse.shape(-3.0, DT)
    inverse.reset()
    assert inverse.shape(1.0, DT) == first


@pytest.mark.parametrize("name", ["absmc", "smc"])
def test_the_inverse_is_there_only_when_the_gains_ask_for_it(name):
    assert make_controller(name, SLOW_VALVE, None, gain_set="bench").valve is None
    law = make_controller(name, SLOW_VALVE, {"valve_inverse": 1}, gain_set="bench")
    assert law.valve is not None and law.valve.bw_hz == 80.0
    assert not hasattr(make_controller("pid", SLOW_VALVE, None, gain_set="bench"), "valve")


@pytest.mark.parametrize(("model", "reason"), [
    (load_plant("paper"), "ideal valve"),  # nothing to invert
    (dataclasses.replace(SLOW_VALVE, valve_zeta=3.0), "valve_zeta 3 > 1"),  # would lift ~18x
])
def test_a_model_whose_valve_cannot_be_inverted_is_refused_in_one_line(model, reason):
    with pytest.raises(ControlConfigError, match=reason):
        make_controller("absmc", model, {"valve_inverse": 1}, gain_set="bench")


def test_a_gain_file_without_the_key_has_no_inverse_and_one_with_2_is_refused(tmp_path):
    assert resolve_gains("absmc", "bench")["valve_inverse"] == 0
    path = tmp_path / "g.toml"
    text = (importlib.resources.files("rig") / "data" / "gains" / "bench.toml").read_text()
    path.write_text(text.replace("b0_floor = 0.05", "b0_floor = 0.05\nvalve_inverse = 2", 1))
    with pytest.raises(ControlConfigError, match=r"g\.toml: absmc\.valve_inverse"):
        resolve_gains("absmc", str(path))


def test_a_valve_without_bandwidth_is_refused():
    with pytest.raises(ValueError, match="valve_bw_hz"):
        ValveInverse(0.0, 0.7)
