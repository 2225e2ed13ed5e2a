"""Rich tables of the bench figures: one per part and one of every budget."""

from __future__ import annotations

from typing import Any

from rich.table import Table


def _misses_per_run(r: dict[str, Any], kinds: tuple[str, str]) -> str:
    """Each run's deadline-miss count: at a few per run, the medians alone hide how few."""
    return "; ".join(f"{kind} {[x['misses'] for x in r[kind + '_runs']]}" for kind in kinds)


def _paired_table(title: str, r: dict[str, Any], kinds: tuple[str, str],
                  headers: tuple[str, str]) -> Table:
    """The medians of two alternated kinds of real-time run and their ratios."""
    t = _table(title, ("", *headers, "ratio"))
    for key, label in (("miss_fraction", "deadline-miss fraction"),
                       ("lateness_p50_us", "lateness p50 µs"),
                       ("lateness_p99_us", "lateness p99 µs"),
                       ("lateness_p999_us", "lateness p99.9 µs")):
        digits = 5 if key == "miss_fraction" else 1
        t.add_row(label, *(_f(r[kind][key], digits) for kind in kinds),
                  _f(r["ratios"][key], 2))
    return t

def _f(value: Any, digits: int = 1) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _table(title: str, columns: tuple[str, ...]) -> Table:
    table = Table(title=title)
    for i, column in enumerate(columns):
        table.add_column(column, justify="left" if i == 0 else "right")
    return table


def part_table(name: str, r: dict[str, Any]) -> Table:
    if name == "codec":
        t = _table(f"codec: µs per call, median of {r['rounds']} rounds × {r['number']}",
                   ("frame op", "fast µs", "cantools µs", "cantools/fast"))
        for row in r["results"]:
            t.add_row(f"{row['frame']} {row['op']}", _f(row["fast_us"], 3),
                      _f(row["cantools_us"], 3), _f(row["ratio"]))
        return t
    if name == "cycle":
        t = _table(f"cycle: host work per lockstep cycle, µs ({r['rounds']} × "
                   f"{r['cycles_per_run']} cycles per kind)", ("stage", "median", "p99"))
        for stage, v in r["stages_us"].items():
            t.add_row(stage, _f(v["median"], 2), _f(v["p99"], 2))
        t.add_section()
        t.add_row("sum, instrumented", _f(r["breakdown_total_us"]["median"], 2),
                  _f(r["breakdown_total_us"]["p99"], 2))
        t.add_row("[bold]host total[/] (uninstrumented run)", _f(r["total_us"]["median"], 2),
                  _f(r["total_us"]["p99"], 2))
        t.add_row("host total without bus send", _f(r["total_without_bus_send_median_us"], 2),
                  "")
        t.add_row("emulator (not host work)", _f(r["emulator_us"]["median"], 2),
                  _f(r["emulator_us"]["p99"], 2))
        t.caption = (f"{r['sends_per_cycle']:g} sends and {r['recvs_per_cycle']:g} receives "
                     f"per cycle; bus send = {100 * r['bus_send_share_of_budget']:.0f} % of the "
                     f"25 µs budget; instrumentation adds ~{r['instrumentation_us']:.1f} µs, "
                     "most of it in 'loop (other)'")
        return t
    if name == "realtime":
        t = _paired_table(f"realtime: {r['pairs']} alternated pairs × {r['seconds']:g} s", r,
                          ("rig", "bare"), ("rig run", "bare loop"))
        exits = "; ".join(f"{x['cycles']} cycles, {x['exit']}" for x in r["rig_runs"])
        drawn = ", ".join(str(x["dashboard_bytes"]) for x in r["rig_runs"])
        misses = _misses_per_run(r, ("rig", "bare"))
        t.caption = (f"p99 rig − bare (median of pairs) {r['p99_delta_us']:.1f} µs; misses per "
                     f"run: {misses}; dashboard rendered: {r['dashboard_rendered']} ({drawn} "
                     f"bytes); rig run: {exits}")
        return t
    if name == "helpers":
        t = _paired_table(f"helpers: {r['pairs']} alternated pairs × {r['seconds']:g} s", r,
                          ("on", "off"), ("dashboard + recorder on", "off"))
        misses = _misses_per_run(r, ("on", "off"))
        t.caption = (f"p99 on − off (median of pairs) {r['p99_delta_us']:.1f} µs; misses per "
                     f"run: {misses}")
        return t
    if name == "lockstep":
        t = _table(f"lockstep: median of {r['rounds']} alternated rounds × {r['seconds']:g} s",
                   ("", "µs per cycle", "× real time"))
        t.add_row("full stack (host + emulator)", _f(r["full_stack_us_per_cycle"]),
                  _f(r["full_stack_x_real_time"]))
        t.add_row("emulator alone (serve_pending)", _f(r["emulator_us_per_cycle"]),
                  _f(r["emulator_x_real_time"]))
        t.add_row("emulator + minimal host", _f(r["emulator_loop_minimal_host_us"]), "")
        return t
    if name == "growth":
        t = _table("growth: lockstep runs, short / long / short",
                   ("run", "µs per cycle", "RSS before MiB", "RSS after MiB", "anon Δ MiB",
                    "shmem Δ MiB"))
        for run in r["runs"]:
            t.add_row(f"{run['seconds']:g} s", _f(run["us_per_cycle"]),
                      _f(run["rss_before"] / 2**20), _f(run["rss_after"] / 2**20),
                      _f(run["anon_growth"] / 2**20, 2), _f(run["shmem_growth"] / 2**20, 2))
        t.caption = (f"per-cycle long/short {r['per_cycle_ratio']:.3f}; rings "
                     f"{r['runs'][0]['ring_bytes'] / 2**20:.1f} MiB of shared memory")
        return t
    t = _table("compare: rig compare", ("", "value"))
    if not r["available"]:
        t.add_row("not available", r["reason"])
    else:
        t.add_row("wall s" + (" (--quick)" if r["quick"] else ""), _f(r["wall_s"]))
        t.add_row("exit code", str(r["exit_code"]))
    return t


def budget_table(doc: dict[str, Any]) -> Table:
    t = _table("budgets", ("part", "figure", "value", "budget", ""))
    for name, part in doc["parts"].items():
        if not part["budgets"]:
            t.add_row(name, "(no budget in this run)", "", "", "")
        for b in part["budgets"]:
            mark = "[green]ok[/]" if b["ok"] else "[bold red]MISSED[/]"
            t.add_row(name, b["name"], f"{_f(b['value'], 3)} {b['unit']}",
                      f"{b['op']} {b['limit']:g} {b['unit']}", mark)
    return t
