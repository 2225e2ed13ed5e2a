"""check_feasibility against the paper's and the bench's cylinder (ERRATA, Section 4 text)."""

import pytest

from rig.plant import load_plant
from rig.trajectory import check_feasibility, make_reference


@pytest.fixture(scope="module", params=["paper", "bench"])
def plant(request):
    return load_plant(request.param)


def test_printed_quasi_sine_is_infeasible(plant):
    warnings = check_feasibility(make_reference("quasi-sine", ramp_s=0.0), plant, 2.0)
    force = [w for w in warnings if w.startswith("force:")]
    assert force, warnings
    # ~22 kN needed (ERRATA) against 4.08 kN of stall force.
    kn = float(force[0].split("=")[1].split("kN")[0])
    assert 20.0 < kn < 27.0
    assert any(w.startswith("voltage:") for w in warnings)


@pytest.mark.parametrize(
    ("kind", "params"),
    [
        ("quasi-sine-1hz", {}),
        ("sine", {}),
        ("multisine", {}),
        ("step", {}),
        ("stochastic", {"duration_s": 4.0}),
        ("el-centro", {}),
    ],
)
def test_the_feasible_references_pass(plant, kind, params):
    ref = make_reference(kind, **params)
    assert check_feasibility(ref, plant, ref.duration_s or 3.0, dt=1e-3) == []


def test_stroke_is_checked(plant):
    warnings = check_feasibility(make_reference("sine", amplitude_m=0.2), plant, 2.0)
    assert len(warnings) == 1 and warnings[0].startswith("stroke:")
