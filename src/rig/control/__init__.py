"""Position controllers (ABSMC, SMC, PID) behind one interface, their gain sets, and the state
estimators that feed them."""

from rig.control.absmc import ABSMC
from rig.control.base import Controller, ModelTerms
from rig.control.factory import make_controller
from rig.control.gains import CONTROLLERS, GAIN_SPECS, ControlConfigError, load_gain_set
from rig.control.observer import IdealState, Observer, StateEstimator
from rig.control.pid import PID
from rig.control.smc import SMC

__all__ = [
    "ABSMC",
    "CONTROLLERS",
    "GAIN_SPECS",
    "PID",
    "SMC",
    "ControlConfigError",
    "Controller",
    "IdealState",
    "ModelTerms",
    "Observer",
    "StateEstimator",
    "load_gain_set",
    "make_controller",
]
