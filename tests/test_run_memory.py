"""A run's memory does not grow with its duration: a 24 h run allocates what a 1 min run does.

Why: the host used to keep every cycle of the run in its trace (7 floats a cycle: 4.8 GB for
24 h at 1 kHz, touched before the first cycle). The assertions are on the buffers the run
really allocated, not on RSS (noisy); the RSS figures are in the commit that bounded them.
"""

from __future__ import annotations

import signal
from contextlib import ExitStack
from functools import partial

from rig.config import parse_experiment, parse_rig
from rig.host.run import Run, RunRequest
from rig.host.stack import create_rings
from test_faults_support import At


def buffers(run: Run) -> dict[str, int]:
    """Bytes of each per-cycle array of the run's trace."""
    trace = run.trace
    return {name: len(getattr(trace, name)) * getattr(trace, name).itemsize
            for name in ("t", "xd", "xd2", "y", "x3", "u", "sat")}


def test_a_24_h_run_allocates_the_buffers_of_a_1_min_run(tmp_path, channel):
    # The feasibility check scans bounded windows (rig.trajectory.feasibility), so the whole
    # build is measured, not only the trace.
    rig_profile = parse_rig({"name": "mem", "bus": {"interface": "virtual", "channel": channel},
                             "emulator": {"plant": "bench", "seed": 1}}, "<mem rig>")
    seen = {}
    for duration in (60.0, 86_400.0):
        exp = parse_experiment({"name": "sine", "duration_s": duration}, "<sine>")
        run = Run(RunRequest(rig=rig_profile, experiment=exp, lockstep=True,
                             out_dir=tmp_path / f"run-{duration:g}", record=True, quiet=True))
        # asks the run to stop in step 200, as SIGINT would
        run.controller = At(run.controller, 200, partial(setattr, run, "_signal", signal.SIGINT))
        summary = run.execute()
        assert summary["exit"] == "stopped: SIGINT received", summary["exit"]
        assert summary["cycles"] == 200 and summary["recording"]["cycles_recorded"] == 200
        seen[duration] = buffers(run)
    assert seen[60.0] == seen[86_400.0]
    assert sum(seen[86_400.0].values()) < 1 << 20  # a fixed block, not 24 h of cycles
    # The rings the recorder reads are sized by the period only (RING_SECONDS of cycles).
    with ExitStack() as stack:
        cycles, frames = create_rings(stack, rig_profile.cycle.period_s)
        assert cycles.capacity * cycles.record_size < 8 << 20
        assert frames.capacity * frames.record_size < 8 << 20
