"""`rig tune`: optuna search of a controller's gains on the emulated plant, through the stack.

Every candidate runs the paper's references with the full stack in lockstep (rig.tune.objective)
on a spread of plants (rig.tune.draws) and is scored on the worst; the study (rig.tune.study)
is resumable and can be shared by workers on several machines. The out folder gets gains.toml,
tune.md and tune.png (rig.tune.report).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from rig.errors import ConfigError

EXIT_OK, EXIT_NONE = 0, 1
# The spread of plants a candidate is scored on (rig.tune.draws), here for `rig identify` too:
SE_WIDTH = 2.0  # draws within ±2 standard errors of an identified plant
SPREAD = 0.2  # the default ± fraction of each parameter, for a plant nobody identified


def default_storage(out: Path) -> str:
    """The study's storage when --storage is not given: SQLite in the out folder."""
    return f"sqlite:///{(out / 'tune.db').resolve()}"


def _int(minimum: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} must be >= {minimum}")
        return value

    return parse


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be between 0 and 1 (exclusive)")
    return value


def _spec(args: argparse.Namespace):
    from rig.tune.study import TuneSpec

    if args.worker and not args.storage:
        raise ConfigError("--worker: needs --storage URL (the study the other machines share)")
    if args.storage and "://" not in args.storage:
        raise ConfigError(f"--storage {args.storage}: not a database URL "
                          "(e.g. sqlite:///tune.db, postgresql://user@host/db)")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create ({exc.strerror})") from None
    storage = args.storage or default_storage(out)
    return TuneSpec(rig=args.rig, model=args.model, controller=args.controller,
                    trials=args.trials, draws=args.draws, spread=args.spread, seed=args.seed,
                    max_saturation=args.max_saturation, out=str(out), storage=storage,
                    quick=args.quick)


def _progress(spec):
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    progress = Progress(TextColumn("rig tune {task.fields[controller]}"), BarColumn(),
                        MofNCompleteColumn(), TextColumn("best {task.fields[best]}"),
                        TimeElapsedColumn(), console=Console(stderr=True), transient=False)
    task = progress.add_task("tune", total=spec.trials, controller=spec.controller, best="–")
    return progress, task


def _update(progress, task, study) -> None:
    from rig.tune.study import feasible_best, finished

    done = study.get_trials(deepcopy=False, states=finished())
    best = feasible_best(done)
    progress.update(task, completed=min(len(done), progress.tasks[0].total),
                    best="–" if best is None else f"{best.value:.4f} (trial {best.number})")


def _cmd_tune(args: argparse.Namespace) -> int:
    from rig.margins import require_control
    from rig.tune.study import open_study, optimize, optimize_parallel, require_optuna

    require_optuna()
    require_control("rig tune")  # the linear check of the best, whatever --no-margins says
    spec = _spec(args)
    study, _ = open_study(spec, create=not args.worker)  # bad settings: one line, before work
    started = time.perf_counter()
    progress, task = _progress(spec)
    with progress:
        _update(progress, task, study)
        if args.jobs == 1:
            optimize(spec, create=not args.worker,
                     callback=lambda s, _t: _update(progress, task, s))
        else:
            optimize_parallel(spec, args.jobs, lambda s: _update(progress, task, s),
                              create=not args.worker)
    if args.worker:
        return EXIT_OK
    from rig.tune.finish import finish

    return finish(spec, time.perf_counter() - started, margins=not args.no_margins)


def add_subparser(subparsers) -> None:
    """Add `rig tune` to the `rig` command's subparsers."""
    p = subparsers.add_parser("tune", help="optuna search of gains on the emulated plant, "
                                           "robust over a spread of it")
    p.add_argument("--rig", help="an emulated rig profile (default: the embedded simulated rig)")
    p.add_argument("--model", metavar="PLANT.toml",
                   help="the plant to tune on: the emulator runs it and the controllers "
                        "believe it (default: the rig's emulator plant and [model] plant); a "
                        "[standard_error] table sets the spread")
    p.add_argument("--controller", choices=("absmc", "smc", "pid"), default="absmc")
    p.add_argument("--trials", type=_int(1), default=200,
                   help="finished (complete or pruned) trials the study should have "
                        "(default 200; a resumed study goes on up to this)")
    p.add_argument("--jobs", type=_int(1), default=1, help="worker processes here (default 1)")
    p.add_argument("--storage", metavar="URL",
                   help="optuna storage URL (default: sqlite in the out folder)")
    p.add_argument("--worker", action="store_true",
                   help="join the study in --storage and run trials; no report")
    p.add_argument("--seed", type=_int(0), default=0, help="sampler and plant-draw seed")
    p.add_argument("--draws", type=_int(1), default=3,
                   help="plants per candidate: the model and N-1 draws (default 3)")
    p.add_argument("--spread", type=_fraction, default=SPREAD,
                   help=f"± fraction per parameter without standard errors (default {SPREAD})")
    p.add_argument("--max-saturation", type=_fraction, default=0.02,
                   help="largest saturated fraction of cycles (default 0.02)")
    p.add_argument("--out", default="tune", help="out folder (default: tune)")
    p.add_argument("--quick", action="store_true",
                   help="two short references (tests and smoke runs)")
    p.add_argument("--no-margins", action="store_true",
                   help="leave the margins table out of tune.md (the constraint still holds)")
    p.set_defaults(func=_cmd_tune)
