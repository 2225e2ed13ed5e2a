"""``render(state)``: the dashboard as a rich renderable, a pure function of a DashboardState.

Pure so it can be tested by printing into ``rich.console.Console(record=True)`` and reused by
``rig monitor``. Units at this edge only: mm, bar, µs; everything in the state is SI.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from rich.console import Group, RenderableType
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from rig.dashboard.state import DashboardState
from rig.record.layout import CondState

U_MAX = 24.0  # valve voltage full scale, V
_BLOCKS = "▁▂▃▄▅▆▇█"
_COND_STYLE = {"BOOT": "yellow", "DISABLED": "yellow", "ENABLED": "bold green", "FAULT": "bold red"}
_RUN_STYLE = {"STARTING": "yellow", "RUNNING": "bold green", "STOPPING": "yellow", "DONE": "cyan"}


def sparkline(values: np.ndarray, width: int) -> str:
    """Unicode block sparkline of ``values`` (bucket means), scaled to their own range."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if len(values) == 0 or width <= 0:
        return ""
    buckets = [float(b.mean()) for b in np.array_split(values, min(width, len(values)))]
    lo, hi = min(buckets), max(buckets)
    if hi - lo <= 0:
        return _BLOCKS[0] * len(buckets)
    scale = (len(_BLOCKS) - 1) / (hi - lo)
    return "".join(_BLOCKS[round((b - lo) * scale)] for b in buckets)


def voltage_bar(u: float, width: int = 41, u_max: float = U_MAX) -> Text:
    """A centred bar from -u_max to +u_max with the fill from 0 to ``u``."""
    half = width // 2
    cells = ["─"] * (2 * half + 1)
    cells[half] = "│"
    if math.isfinite(u):
        pos = half + round(max(-1.0, min(1.0, u / u_max)) * half)
        for i in range(min(pos, half), max(pos, half) + 1):
            if i != half:  # the centre mark stays visible
                cells[i] = "█"
    style = "red" if math.isfinite(u) and abs(u) >= u_max else "cyan"
    return Text("-24 ", style="dim") + Text("".join(cells), style=style) + Text(" +24", style="dim")


def _num(value: float, fmt: str, unit: str = "") -> str:
    if value is None or not math.isfinite(value):
        return "—"
    return f"{value:{fmt}}{unit}"


def _label(value: Any) -> str:
    """A short text for a metadata entry that may be a string or a table."""
    if value is None:
        return "—"
    if isinstance(value, dict):
        for key in ("name", "kind", "type"):
            if key in value:
                return str(value[key])
        return ", ".join(f"{k}={v}" for k, v in value.items())
    return str(value)


def _kv_table(rows: list[tuple[str, RenderableType | str]]) -> Table:
    table = Table.grid(padding=(0, 1))
    table.add_column(style="dim", no_wrap=True)
    table.add_column(no_wrap=True)
    for key, value in rows:
        table.add_row(key, value)
    return table


def _header(state: DashboardState, last) -> Text:
    meta = state.meta
    cond = CondState(int(last["cond_state"])).name if last is not None else "—"
    elapsed = float(last["t"]) if last is not None else float("nan")
    duration = meta.get("duration_s")
    text = Text()
    text.append("rig ", style="bold")
    text.append(f"{_label(meta.get('experiment'))}  ", style="bold")
    text.append(f"controller {_label(meta.get('controller'))}  ")
    text.append(f"trajectory {_label(meta.get('trajectory'))}  ")
    text.append("run ")
    text.append(state.run_state, style=_RUN_STYLE.get(state.run_state, ""))
    text.append("  conditioner ")
    text.append(cond, style=_COND_STYLE.get(cond, ""))
    if last is not None and last["cond_fault"]:
        text.append(f" (fault {int(last['cond_fault'])})", style="red")
    dur = f" / {duration:.1f}" if isinstance(duration, (int, float)) else ""
    text.append(f"  t {_num(elapsed, '.1f')}{dur} s")
    return text


def _tracking(state: DashboardState, last) -> Panel:
    xd = float(last["xd"]) if last is not None else math.nan
    y = float(last["y"]) if last is not None else math.nan
    rows = [
        ("reference", _num(xd * 1e3, ".3f", " mm")),
        ("position", _num(y * 1e3, ".3f", " mm")),
        ("error", _num((xd - y) * 1e3, "+.3f", " mm")),
        ("M_e", _num(state.max_abs_error * 1e3 if state.error_samples else math.nan, ".3f", " mm")),
        ("μ_e", _num(state.mean_abs_error * 1e3, ".3f", " mm")),
    ]
    return Panel(_kv_table(rows), title="tracking", border_style="blue")


def _valve(state: DashboardState, last) -> Panel:
    u = float(last["u"]) if last is not None else math.nan
    u_raw = float(last["u_raw"]) if last is not None else math.nan
    sat_now = last is not None and bool(last["sat"])
    rows = [
        ("u", Text(_num(u, "+.2f", " V"), style="bold red" if sat_now else "bold")),
        ("u_raw", _num(u_raw, "+.2f", " V")),
        ("sat 5 s", f"{state.window_saturation_share * 100:.1f} %"),
        ("sat run", f"{state.saturation_share * 100:.1f} %"),
    ]
    body = Group(voltage_bar(u, width=27), _kv_table(rows))
    return Panel(body, title="valve (±24 V)", border_style="blue")


def _hydraulics(last) -> Panel:
    def val(name: str) -> float:
        return float(last[name]) if last is not None else math.nan

    rows = [
        ("p_A", _num(val("pA") / 1e5, ".2f", " bar")),
        ("p_B", _num(val("pB") / 1e5, ".2f", " bar")),
        ("P_L", _num(val("PL") / 1e5, "+.2f", " bar")),
        ("F̂", _num(val("F_hat"), "+.1f", " m/s³")),
        ("f_load", _num(val("f_load"), "+.1f", " N")),
        ("σ", _num(val("sigma"), "+.4g")),
    ]
    return Panel(_kv_table(rows), title="pressures · estimator", border_style="blue")


def _timing(state: DashboardState, last) -> Panel:
    table = Table(box=None, padding=(0, 1), show_edge=False, header_style="dim")
    table.add_column("µs", style="dim", no_wrap=True)
    for head in ("p50", "p99", "max"):
        table.add_column(head, justify="right", no_wrap=True)
    for label, name in (
        ("lateness", "lateness"),
        ("feedback", "fb_latency"),
        ("compute", "compute"),
        ("command", "cmd_offset"),
    ):
        table.add_row(label, *(_num(v * 1e6, ".1f") for v in state.percentiles(name)))

    def count(name: str) -> str:
        return str(int(last[name])) if last is not None else "—"

    counts = Text(
        f"misses {count('deadline_misses')}  streak {count('longest_miss_streak')}  "
        f"fb missing {count('feedback_missing')}"
    )
    policy = Text(f"policy {_label(state.meta.get('policy'))}", style="dim")
    return Panel(Group(table, counts, policy), title="loop timing (last 5 s)", border_style="blue")


def _bus(state: DashboardState, last) -> Panel:
    def count(name: str) -> str:
        return str(int(last[name])) if last is not None else "—"

    bus = state.meta.get("bus")
    rows = [
        ("tx frames/s", _num(state.rate("tx_frames"), ".0f")),
        ("rx frames/s", _num(state.rate("rx_frames"), ".0f")),
        ("CRC errors", count("crc_errors")),
        ("counter errors", count("counter_errors")),
        ("error frames", count("error_frames")),
    ]
    title = "bus " + (_bus_label(bus) if isinstance(bus, dict) else _label(bus))
    return Panel(_kv_table(rows), title=title, border_style="blue")


def _bus_label(bus: dict[str, Any]) -> str:
    parts = [str(bus[k]) for k in ("interface", "channel") if bus.get(k) is not None]
    if bus.get("bitrate"):
        rate = int(bus["bitrate"])
        parts.append(f"{rate / 1e6:g} Mbit/s" if rate >= 1_000_000 else f"{rate / 1e3:g} kbit/s")
    return " ".join(parts) or "—"


def _faults(state: DashboardState, last) -> Panel:
    meta = state.meta
    trip = meta.get("last_trip")
    cause = trip if not isinstance(trip, dict) else trip.get("cause", json.dumps(trip))
    cond = CondState(int(last["cond_state"])).name if last is not None else "—"
    rows = [
        ("conditioner", Text(cond, style=_COND_STYLE.get(cond, ""))),
        ("fault code", str(int(last["cond_fault"])) if last is not None else "—"),
        ("trips", str(int(last["trips"])) if last is not None else "—"),
        ("last trip", Text(_label(cause), style="red" if trip else "")),
        ("stop reason", _label(meta.get("stop_reason"))),
    ]
    return Panel(_kv_table(rows), title="interlocks · faults", border_style="blue")


def _sparklines(state: DashboardState, width: int = 80) -> Panel:
    w = state.window
    err_mm = (w["xd"] - w["y"]) * 1e3
    u = w["u"]
    rows = []
    for label, values, unit in (("error", err_mm, "mm"), ("u", u, "V")):
        finite = values[np.isfinite(values)]
        span = (
            f"[{finite.min():+.3g}, {finite.max():+.3g}] {unit}" if len(finite) else f"[—] {unit}"
        )
        rows.append((label, Text(sparkline(values, width), style="cyan") + Text("  " + span)))
    return Panel(_kv_table(rows), title=f"last {state.window_s:.0f} s", border_style="blue")


def render(state: DashboardState) -> RenderableType:
    """The whole dashboard for ``state``."""
    last = state.last
    parts: list[RenderableType] = [_header(state, last)]
    if state.lost > 0:
        parts.append(
            Panel(
                Text(
                    f"dashboard fell behind: {state.lost} records lost "
                    "(statistics skip them; the recorder has its own reader)",
                    style="bold",
                ),
                title="WARNING",
                border_style="bold red",
                style="red",
            )
        )
    if state.host_lost:
        parts.append(Text("host process is gone: the run ended without DONE", style="bold red"))
    grid = Table.grid(expand=True)
    for _ in range(3):
        grid.add_column(ratio=1)
    grid.add_row(_tracking(state, last), _valve(state, last), _hydraulics(last))
    grid.add_row(_timing(state, last), _bus(state, last), _faults(state, last))
    parts.append(grid)
    parts.append(_sparklines(state))
    footer = Text("s / q: safe stop   Ctrl-C: safe stop", style="dim")
    if state.stop_requested:
        footer = Text("stop requested — waiting for the host to stop safely", style="bold yellow")
    parts.append(footer)
    return Group(*parts)
