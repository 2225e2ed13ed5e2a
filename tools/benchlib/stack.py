"""The full host stack of `rig run --lockstep` on the embedded simulated rig, built in-process.

`rig.host.run.Run` validates the request and builds the controller, estimator, reference and
emulator; this module then wires the bus, the shared-memory rings, the frame tap, the driver,
the scheduler, the interlocks and the Cycle exactly as `Run.execute` does, runs the pre-roll and
enables, and leaves `Cycle.run` to the caller to time. Only the run's bookkeeping around the
cycle (recorder and dashboard processes, summary) is left out: it is not in the cycle.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

from rig.config import load_experiment, load_rig
from rig.host.bus import Link, open_bus
from rig.host.client import ConditionerClient
from rig.host.cycle import Cycle, CycleResult, RampedReference, Trace
from rig.host.pacing import pacing_for
from rig.host.run import RAMP_S, Run, RunRequest, create_rings, frame_tap
from rig.host.safety import Interlocks
from rig.host.scheduler import Scheduler
from rig.protocol import load_protocol
from rig.record import Ring


@dataclass
class Stack:
    run: Run
    driver: ConditionerClient
    scheduler: Scheduler
    cycle: Cycle
    trace: Trace
    reference: RampedReference
    cycles_ring: Ring
    frames_ring: Ring
    n_cycles: int
    stack: ExitStack

    def run_cycles(self) -> tuple[CycleResult, float]:
        """The enabled cycles, the only thing the benchmarks time, and their wall time [s]."""
        t0 = time.perf_counter()
        result = self.cycle.run(self.reference, self.scheduler.cycle, self.n_cycles,
                                self.trace)
        return result, time.perf_counter() - t0

    def close(self) -> None:
        self.driver.safe_stop()
        self.stack.close()


def build(duration_s: float, scheduler_class: type[Scheduler] = Scheduler,
          wrap: Callable[[Stack], None] | None = None) -> Stack:
    """The lockstep stack for `duration_s` of enabled cycles, pre-rolled and enabled.

    `scheduler_class` may be a timing subclass; `wrap(stack)` may replace parts with timed
    wrappers before the pre-roll (the benchmark resets its counters after it).
    """
    rig = load_rig(None)
    experiment = load_experiment(None)
    out = Path(tempfile.mkdtemp(prefix="rig-bench-"))
    run = Run(RunRequest(rig=rig, experiment=experiment, lockstep=True, duration_s=duration_s,
                         record=False, quiet=True, out_dir=out))
    stack = ExitStack()
    try:
        bus = open_bus(rig.bus)
        stack.callback(bus.shutdown)
        cycles_ring, frames_ring = create_rings(stack, rig.cycle.period_s)
        link = Link(bus, tap=frame_tap(frames_ring.publish))
        pump = run.embedded.start(stack)
        driver = ConditionerClient(link, load_protocol(), pump=pump)
        scheduler = scheduler_class(
            rig.cycle.period_s, rig.cycle.spin_s, rig.cycle.policy,
            rig.cycle.max_consecutive_misses, rig.cycle.max_misses_per_s, True,
        )
        interlocks = Interlocks(rig.limits, rig.cycle.period_s,
                                rig.conditioner.heartbeat_timeout_s)
        pacing = pacing_for(scheduler, True, True, rig.cycle.feedback_deadline_s,
                            rig.cycle.command_deadline_s, rig.cycle.lockstep_timeout_s)
        cycle = Cycle(driver, pacing, run.controller, run.estimator, interlocks,
                      publish=cycles_ring.publish, stop_requested=lambda: False,
                      calibrate=run.calibration.apply)
        trace = Trace(run.n_cycles + 1)
        built = Stack(run, driver, scheduler, cycle, trace, None, cycles_ring, frames_ring,
                      run.n_cycles, stack)
        if wrap is not None:
            wrap(built)
        scheduler.start()
        reason = run._preroll(driver, scheduler, cycle, lambda: False)
        if reason is not None:
            raise RuntimeError(f"bench stack: pre-roll failed: {reason}")
        run.controller.reset()
        y0 = run.calibration.apply(driver.position, driver.pressure_a, driver.pressure_b)
        run.estimator.reset(y0[0], y0[1] - y0[2])
        built.reference = RampedReference(run.reference, y0[0], RAMP_S)
        run.embedded.on_enable()
        return built
    except BaseException:
        stack.close()
        raise
