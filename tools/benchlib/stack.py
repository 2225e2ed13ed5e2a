"""The full host stack of `rig run --lockstep` on the embedded simulated rig, built in-process.

`rig.host.run.Run` validates the request and builds the controller, estimator, reference and
emulator; `Run.open_stack` gives the very HostStack `rig run` enters (rings, control block, frame
tap, client, scheduler, pacing, interlocks), `HostStack.make_cycle` its Cycle, and this module
runs the pre-roll and the enable step of that stack, leaving the enabled cycles
(`HostStack.run_cycles`) to the caller to time. Only the run's bookkeeping around the cycle
(recorder and dashboard processes, summary) is left out: it is not in the cycle.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rig.config import load_experiment, load_rig
from rig.host.client import ConditionerClient
from rig.host.cycle import Cycle, CycleResult, RampedReference, Trace
from rig.host.run import Run, RunRequest
from rig.host.scheduler import Scheduler
from rig.host.stack import HostStack
from rig.record import Ring


@dataclass
class Stack:
    run: Run
    host: HostStack
    cycle: Cycle
    trace: Trace
    reference: RampedReference | None
    n_cycles: int

    @property
    def driver(self) -> ConditionerClient:
        return self.host.driver

    @property
    def scheduler(self) -> Scheduler:
        return self.host.scheduler

    @property
    def cycles_ring(self) -> Ring:
        return self.host.cycles_ring

    @property
    def frames_ring(self) -> Ring:
        return self.host.frames_ring

    def run_cycles(self) -> tuple[CycleResult, float]:
        """The enabled cycles, the only thing the benchmarks time, and their wall time [s]."""
        t0 = time.perf_counter()
        result = self.host.run_cycles(self.cycle, self.reference, self.n_cycles, self.trace)
        return result, time.perf_counter() - t0

    def close(self) -> None:
        """The safe stop as the last frames, then the stack closed (HostStack's exit)."""
        self.host.close()


def build(duration_s: float, scheduler_class: type[Scheduler] = Scheduler,
          wrap: Callable[[Stack], None] | None = None) -> Stack:
    """The lockstep stack for `duration_s` of enabled cycles, pre-rolled and enabled.

    `scheduler_class` may be a timing subclass; `wrap(stack)` may replace parts with timed
    wrappers before the pre-roll (the benchmark resets its counters after it).
    """
    out = Path(tempfile.mkdtemp(prefix="rig-bench-"))
    run = Run(RunRequest(rig=load_rig(None), experiment=load_experiment(None), lockstep=True,
                         duration_s=duration_s, record=False, quiet=True, out_dir=out))
    host = run.open_stack(scheduler_class).__enter__()
    try:
        cycle = host.make_cycle(run.controller, run.estimator, run.calibration.apply)
        built = Stack(run, host, cycle, Trace(run.n_cycles + 1), None, run.n_cycles)
        if wrap is not None:
            wrap(built)
        host.scheduler.start()
        stop = host.preroll(cycle)
        if stop is not None:
            raise RuntimeError(f"bench stack: pre-roll failed: {stop}")
        built.reference = host.enable(cycle, run.reference)
        return built
    except BaseException:
        host.close()
        raise
