"""The margins column of `rig compare`: every plant/gain pair's gain and delay margins.

Each controller of each configuration gets `rig.margins.loop_margins` (stack bisection with
COARSE_STEPS, 9 probe runs, and the linear cross-check) in the study's worker pool. The figures
are cached in OUT/margins-cache.json under a digest of everything they depend on (the plant
and gain files' text, the controller, the rig version, the steps), so a second `rig compare`
into the same folder pays nothing for them.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
from importlib import resources
from pathlib import Path
from typing import Any

from rig import __version__
from rig.compare.study import CONTROLLERS, Config

CACHE = "margins-cache.json"


def _rig(config: Config):
    from rig.config import parse_rig

    table = {"name": f"compare-margins-{config.plant}",
             "bus": {"interface": "virtual", "channel": f"compare-margins-{config.key}"},
             "model": {"plant": "paper"},
             "emulator": {"plant": config.plant, "mode": "lockstep", "seed": 1}}
    return parse_rig(table, "rig compare: margins")


def _digest(config: Config, controller: str, steps: int) -> str:
    data = resources.files("rig") / "data"
    text = "\n".join([(data / "plants" / f"{config.plant}.toml").read_text("utf-8"),
                      (data / "gains" / f"{config.gain_set}.toml").read_text("utf-8"),
                      controller, __version__, str(steps)])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _one(args: tuple[Config, str, int]) -> dict[str, Any]:
    from rig.margins import loop_margins

    config, controller, steps = args
    return loop_margins(_rig(config), controller, config.gain_set, steps=steps)


def compare_margins(configs: tuple[Config, ...], out_dir: Path, jobs: int) -> dict[str, Any]:
    """{config key: {controller: margins doc}}, computed where the cache has no entry."""
    from rig.margins.measure import COARSE_STEPS

    path = out_dir / CACHE
    try:
        cache = json.loads(path.read_text())
    except (OSError, ValueError):
        cache = {}
    todo = [(c, ctl, COARSE_STEPS) for c in configs for ctl in CONTROLLERS
            if _digest(c, ctl, COARSE_STEPS) not in cache]
    if todo:
        if jobs <= 1:
            docs = [_one(t) for t in todo]
        else:
            with multiprocessing.get_context("spawn").Pool(jobs) as pool:
                docs = pool.map(_one, todo, chunksize=1)
        for (c, ctl, steps), doc in zip(todo, docs, strict=True):
            cache[_digest(c, ctl, steps)] = doc
        path.write_text(json.dumps(cache, indent=2) + "\n")
    return {c.key: {ctl: cache[_digest(c, ctl, COARSE_STEPS)] for ctl in CONTROLLERS}
            for c in configs}


def margin_columns(margins: dict[str, Any] | None, config: Config, controller: str
                   ) -> list[str]:
    """The gains table's two margin cells: 'stack / linear' for gain and for delay."""
    from rig.margins import margin_cells

    doc = (margins or {}).get(config.key, {}).get(controller)
    if doc is None:
        return ["–", "–"]
    g_stack, g_lin, d_stack, d_lin = margin_cells(doc)
    return [f"{g_stack} / {g_lin}", f"{d_stack} / {d_lin}"]


MARGINS_NOTE = ("margins, stack / linear: stack — the loop limit-cycles (the oscillation "
                "detector at its onset threshold, or an interlock) with the controller's output "
                "× k, or with extra dead time in the emulator's plant delay; bisection, 4 steps "
                "(±0.9 dB, ±0.6 ms), 1.5 s lockstep probes held at mid-stroke. linear — the "
                "loop linearised there, python-control. `rig margins` gives finer figures.")
