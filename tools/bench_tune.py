"""Time `rig tune`: trials per minute with 1 and with 2 worker processes, alternated in one run.

A tune's wall time is trials × (lockstep runs per trial × a run's cost) / workers. This runs
the same short study (same seed, same plants, a fresh SQLite study each time) with --jobs 1
and --jobs 2, alternating A/B for --rounds rounds so that the machine's load meets both alike,
and prints for each run the trials per minute, the lockstep runs a trial took on average (a
full trial is references × plants; a stopped one fewer), how many were stopped early, and the
2-worker / 1-worker ratio of the medians, and the CPU seconds a trial took (user + system of
every process: what the load does not change much). The load average is printed before and
after: the machine is shared, so the wall figures are only as steady as it was. With the
kernel's autogroup scheduling (/proc/sys/kernel/sched_autogroup_enabled = 1) all processes of
one session share that session's slice of a busy machine, so a second worker then gains
nothing; on an idle machine it has a core of its own. Timing is a tool, not a test.

    .venv/bin/python tools/bench_tune.py [--trials N] [--rounds R] [--controller absmc]
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

from rig.tune.study import TuneSpec, finished, open_study, optimize, optimize_parallel


def _spec(out: Path, trials: int, controller: str, seed: int) -> TuneSpec:
    return TuneSpec(rig=None, model=None, controller=controller, trials=trials, draws=3,
                    spread=0.2, seed=seed, max_saturation=0.02, out=str(out),
                    storage=f"sqlite:///{(out / 'tune.db').resolve()}")


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process and of its waited-for children."""
    return sum(u.ru_utime + u.ru_stime for u in (resource.getrusage(resource.RUSAGE_SELF),
                                                   resource.getrusage(resource.RUSAGE_CHILDREN)))


def one(jobs: int, trials: int, controller: str, seed: int) -> dict[str, float]:
    """A fresh study of `trials` trials with `jobs` workers: wall time and what the trials ran."""
    with tempfile.TemporaryDirectory(prefix="bench-tune-") as tmp:
        spec = _spec(Path(tmp), trials, controller, seed)
        start, cpu = time.perf_counter(), _cpu_s()
        if jobs == 1:
            optimize(spec)
        else:
            optimize_parallel(spec, jobs, lambda _study: None)
        wall, cpu = time.perf_counter() - start, _cpu_s() - cpu
        study, _ = open_study(spec, create=False)
        done = study.get_trials(deepcopy=False, states=finished())
    runs = [len(t.intermediate_values) or 1 for t in done]  # a trip stops before a report
    return {"wall_s": wall, "trials": len(done), "per_min": 60.0 * len(done) / wall,
            "cpu_per_trial": cpu / len(done),
            "runs_per_trial": statistics.mean(runs),
            "stopped": sum(t.state.name == "PRUNED" for t in done)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--controller", default="absmc", choices=("absmc", "smc", "pid"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}, "
          f"{os.cpu_count()} CPUs; {args.trials} trials of {args.controller}, 3 plants, "
          f"{args.rounds} rounds of jobs 1 / jobs 2")
    rates: dict[int, list[float]] = {1: [], 2: []}
    cpu: list[float] = []
    for r in range(args.rounds):
        for jobs in ((1, 2) if r % 2 == 0 else (2, 1)):
            res = one(jobs, args.trials, args.controller, args.seed)
            rates[jobs].append(res["per_min"])
            cpu.append(res["cpu_per_trial"])
            print(f"round {r + 1} jobs {jobs}: {res['trials']} trials in {res['wall_s']:.1f} s"
                  f" = {res['per_min']:.2f} trials/min, {res['cpu_per_trial']:.1f} CPU s a "
                  f"trial; {res['runs_per_trial']:.1f} lockstep "
                  f"runs a trial; {res['stopped']} stopped early", flush=True)
    m1, m2 = statistics.median(rates[1]), statistics.median(rates[2])
    print(f"median trials/min: jobs 1 {m1:.2f}, jobs 2 {m2:.2f}; ratio {m2 / m1:.2f}; "
          f"200 trials at jobs 2: {200 / m2:.1f} min")
    c = statistics.median(cpu)
    print(f"median CPU per trial {c:.1f} s: 200 trials on 2 otherwise idle cores with 2 "
          f"workers would take {200 * c / 2 / 60:.1f} min")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
