"""The paper's references, each with analytic xd, ẋd, ẍd, x⃛d (SI), and a feasibility check."""

from rig.trajectory.acceleration import AccelerationReference, load_el_centro
from rig.trajectory.analytic import PrefilteredStep, QuasiSine, SineSum
from rig.trajectory.base import Reference, Sample, TrajectoryConfigError
from rig.trajectory.factory import KINDS, make_reference
from rig.trajectory.feasibility import (
    Envelope,
    check_feasibility,
    feasibility_warnings,
    reference_envelope,
)

__all__ = [
    "KINDS",
    "AccelerationReference",
    "Envelope",
    "PrefilteredStep",
    "QuasiSine",
    "Reference",
    "Sample",
    "SineSum",
    "TrajectoryConfigError",
    "check_feasibility",
    "feasibility_warnings",
    "load_el_centro",
    "make_reference",
    "reference_envelope",
]
