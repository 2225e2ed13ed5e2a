"""``render(state)``: the dashboard as a rich renderable, a pure function of a DashboardState.

Pure so it can be tested by printing into ``rich.console.Console(record=True)`` and reused by
``rig monitor``. The renderable lays itself out for the console it is printed on: every panel
has a fixed number of rows, so the trace of position against reference takes whatever height
is left (a few rows at 80×24, most of a large terminal), and no line is ever wider than the
console. Units at this edge only: mm, bar, µs; everything in the state is SI.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from rich.console import Console, ConsoleOptions, Group, RenderableType, RenderResult
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from rig.dashboard.plot import Series, braille_plot, value_range
from rig.dashboard.state import DashboardState
from rig.record.layout import CondState

U_MAX = 24.0  # valve voltage full scale, V
_BLOCKS = "▁▂▃▄▅▆▇█"
_COND_STYLE = {"BOOT": "yellow", "DISABLED": "yellow", "ENABLED": "bold green", "FAULT": "bold red"}
_RUN_STYLE = {"STARTING": "yellow", "RUNNING": "bold green", "STOPPING": "yellow",
              "COMPLETED": "cyan", "STOPPED": "bold red", "DONE": "cyan", "MONITOR": "cyan"}
_ENDED = ("STOPPING", "DONE")
_FRAME_NAMES = frozenset(("SYNC", "FEEDBACK", "COMMAND", "AUX", "STATUS", "DIAG", "CONFIG_REQ",
                          "CONFIG_REPLY"))
_AXIS = 9  # width of the plots' value labels
NO_F_HAT = ("smc", "pid")  # controllers without an uncertainty estimate
WIDE = 180  # from this width the six panels stand in one row
TALL = 30  # from this height the panels show their less urgent rows too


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


def _num(value: float | None, fmt: str, unit: str = "") -> str:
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


def _field(last, name: str) -> float:
    return float(last[name]) if last is not None else math.nan


def _count(last, name: str) -> str:
    if last is None or name not in (last.dtype.names or ()):
        return "—"
    return str(int(last[name]))


@functools.cache
def fault_name(code: int) -> str:
    """The DBC's name of a conditioner fault code (WATCHDOG, ...), "none" for 0.

    The DBC is loaded (cantools, a second of the dashboard's start on a loaded machine) only
    when a fault is shown, so the first frame of a run is not held up by it.
    """
    if code == 0:
        return "none"
    from rig.protocol import load_protocol

    return load_protocol().status.choice("FaultCode", code)


def _kv_table(rows: list[tuple[str, RenderableType | str]]) -> Table:
    table = Table.grid(padding=(0, 1))
    table.add_column(style="dim", no_wrap=True)
    table.add_column(no_wrap=True, overflow="ellipsis")
    for key, value in rows:
        table.add_row(key, value)
    return table


def _panel(body: RenderableType, title: str, rows: int | None = None) -> Panel:
    """A titled box; ``rows`` fixes its height so the panels of a row end together."""
    return Panel(body, title=title, title_align="left", border_style="blue", padding=(0, 1),
                 height=None if rows is None else rows + 2)


# --- what the run and the conditioner are doing ----------------------------------------------
def run_word(state: DashboardState) -> str:
    """RUNNING, STOPPING, and at the end COMPLETED or STOPPED: DONE alone hides a stop."""
    if state.run_state != "DONE":
        return state.run_state
    if state.meta.get("stop_reason"):
        return "STOPPED"
    return "COMPLETED" if state.meta.get("exit") == "completed" else "DONE"


def conditioner_word(state: DashboardState, last) -> str:
    """The conditioner's state as far as it is known now.

    The cycle records end with the last enabled cycle, so after the run they still say
    ENABLED although the safe stop has since sent 0 V with enable off: say that instead. A
    listener's STATUS (``rig monitor``) is the conditioner's own word and wins.
    """
    if state.status.get("state") is not None:
        return str(state.status["state"])
    if last is None:
        return "—"
    name = CondState(int(last["cond_state"])).name
    if state.run_state in _ENDED and name == "ENABLED":
        return "0 V, off sent"
    return name


def _header(state: DashboardState, last, width: int) -> Text:
    """One line, whatever the width: the less important parts go first when it is narrow."""
    meta = state.meta
    duration = meta.get("duration_s")
    dur = f"/{duration:.1f}" if isinstance(duration, (int, float)) else ""
    run, cond = run_word(state), conditioner_word(state, last)
    parts = [
        (Text("rig ", style="bold") + Text(_label(meta.get("experiment")), style="bold"), 0),
        (Text(_label(meta.get("controller"))), 0),
        (Text(f"trajectory {_label(meta.get('trajectory'))}", style="dim"), 2),
        (Text("run ") + Text(run, style=_RUN_STYLE.get(run, "")), 0),
        (Text("conditioner ") + Text(cond, style=_COND_STYLE.get(cond, "yellow")), 0),
        (Text(f"t {_num(_field(last, 't'), '.1f')}{dur} s"), 0),
        (Text(f"policy {_label(meta.get('policy'))}", style="dim"), 1),
    ]
    for drop in (3, 2, 1):
        shown = [text for text, level in parts if level < drop]
        line = Text("  ").join(shown)
        if line.cell_len <= width:
            break
    line.no_wrap = True
    line.truncate(width, overflow="ellipsis")
    return line


def _tracking(state: DashboardState, last) -> Panel:
    xd, y = _field(last, "xd"), _field(last, "y")
    m_e = state.max_abs_error * 1e3 if state.error_samples else math.nan
    rows = [
        ("reference", _num(xd * 1e3, ".3f", " mm")),
        ("position", _num(y * 1e3, ".3f", " mm")),
        ("error", _num((xd - y) * 1e3, "+.3f", " mm")),
        ("M_e", _num(m_e, ".3f", " mm")),
        ("μ_e", _num(state.mean_abs_error * 1e3, ".3f", " mm")),
    ]
    return _panel(_kv_table(rows), "tracking")


def _valve(state: DashboardState, last, inner: int) -> Panel:
    ended = state.run_state in _ENDED
    u = 0.0 if ended and last is not None else _field(last, "u")
    sat_now = last is not None and bool(last["sat"]) and not ended
    rows = [
        ("u", Text(_num(u, "+.2f", " V"), style="bold red" if sat_now else "bold")),
        ("u_raw", _num(_field(last, "u_raw"), "+.2f", " V")),
        ("sat 5 s", f"{state.window_saturation_share * 100:.1f} %"),
        ("sat run", f"{state.saturation_share * 100:.1f} %"),
    ]
    bar = voltage_bar(u, width=max(5, min(41, inner - 10)))
    return _panel(Group(bar, _kv_table(rows)), "valve: safe stop sent" if ended else "valve ±24 V")


def _hydraulics(state: DashboardState, last, tall: bool) -> Panel:
    f_hat = _field(last, "F_hat")
    if _label(state.meta.get("controller")).lower() in NO_F_HAT:
        f_hat = math.nan  # SMC and PID estimate no F: "—", not a zero that looks estimated
    rows = [
        ("p_A", _num(_field(last, "pA") / 1e5, ".2f", " bar")),
        ("p_B", _num(_field(last, "pB") / 1e5, ".2f", " bar")),
        ("P_L", _num(_field(last, "PL") / 1e5, "+.2f", " bar")),
        ("F̂", _num(f_hat, "+.1f", " m/s³")),
        ("load", _num(_field(last, "f_load"), "+.1f", " N")),
    ]
    if tall:
        rows.append(("σ", _num(_field(last, "sigma"), "+.3g")))
    return _panel(_kv_table(rows), "pressure · estimate")


def _timing(state: DashboardState) -> Panel:
    table = Table(box=None, padding=(0, 0, 0, 1), show_edge=False, header_style="dim",
                  pad_edge=False)
    table.add_column("µs", style="dim", no_wrap=True)
    for head in ("p50", "p99", "max"):
        table.add_column(head, justify="right", no_wrap=True)
    for label, name in (("late", "lateness"), ("feedback", "fb_latency"),
                        ("compute", "compute"), ("command", "cmd_offset")):
        table.add_row(label, *(_num(v * 1e6, ".0f") for v in state.percentiles(name)))
    return _panel(table, f"timing, last {state.window_s:.0f} s")


def bus_condition(state: DashboardState) -> tuple[str, str]:
    """(word, style) for the bus over the last second, from the cycle's counters."""
    if state.last is None:
        return "—", ""
    if state.increase("tx_errors") > 0:
        return "send refused", "bold red"
    if state.increase("error_frames") > 0:
        return "error frames", "bold red"
    rx = state.rate("rx_frames")
    if math.isfinite(rx) and rx <= 0:
        return "silent", "bold yellow"
    if state.increase("crc_errors") > 0 or state.increase("counter_errors") > 0:
        return "corrupt frames", "yellow"
    return "ok", "green"


def _bus(state: DashboardState, last, inner: int) -> Panel:
    word, style = bus_condition(state)
    rows = [
        ("state", Text(word, style=style)),
        ("tx/rx /s", f"{_num(state.rate('tx_frames'), '.0f')}/"
                     f"{_num(state.rate('rx_frames'), '.0f')}"),
        ("tx errors", _count(last, "tx_errors")),
        ("CRC/cnt", f"{_count(last, 'crc_errors')}/{_count(last, 'counter_errors')}"),
        ("err frames", _count(last, "error_frames")),
    ]
    return _panel(_kv_table(rows), "bus " + _bus_label(state.meta.get("bus"), inner - 6))


def _bus_label(bus: Any, room: int = 80) -> str:
    """interface, channel and bitrate; the bitrate left out when the title has no room."""
    if not isinstance(bus, dict):
        text = _label(bus)
        return text if len(text) <= room else text.split(":")[0][:room]
    parts = [str(bus[k]) for k in ("interface", "channel") if bus.get(k) is not None]
    if bus.get("bitrate"):
        rate = int(bus["bitrate"])
        text = f"{rate / 1e6:g} Mbit/s" if rate >= 1_000_000 else f"{rate / 1e3:g} kbit/s"
        if len(" ".join([*parts, text])) <= room:
            parts.append(text)
    return " ".join(parts) or "—"


def _interlocks(state: DashboardState, last) -> Panel:
    cond = conditioner_word(state, last)
    fault = int(last["cond_fault"]) if last is not None else 0
    rows = [
        ("cond", Text(cond, style=_COND_STYLE.get(cond, "yellow"))),
        ("fault", Text(fault_name(fault), style="bold red" if fault else "")
         if last is not None else "—"),
        ("trips", _count(last, "trips")),
        ("misses", f"{_count(last, 'deadline_misses')} streak "
                   f"{_count(last, 'longest_miss_streak')}"),
        ("fb miss", _count(last, "feedback_missing")),
    ]
    return _panel(_kv_table(rows), "interlocks")


def _status(state: DashboardState) -> Panel:
    """The conditioner's own report (STATUS, DIAG, AUX frames), for ``rig monitor``."""
    s = state.status
    age = s.get("age_s")
    rows = [
        ("state", Text(str(s.get("state", "—")),
                       style=_COND_STYLE.get(str(s.get("state")), "yellow"))),
        ("fault", Text(str(s.get("fault", "—")),
                       style="bold red" if s.get("fault") not in (None, "NONE") else "")),
        ("heartbeat", _num(age, ".1f", " s ago") if age is not None else "none seen"),
        ("wd trips", str(s.get("watchdog_trips", "—"))),
        ("CRC/cnt/late", "/".join(str(s.get(k, "—")) for k in ("crc", "counter", "late"))),
    ]
    return _panel(_kv_table(rows), "conditioner STATUS")


def _frames(state: DashboardState) -> Panel:
    """How many of each frame a listener saw (``rig monitor``), errors included."""
    seen = state.status.get("frames", {})

    def n(*names: str) -> str:
        return "/".join(str(seen.get(name, 0)) for name in names)

    errors = sum(v for k, v in seen.items() if k not in _FRAME_NAMES)
    rows = [
        ("FEEDBACK", n("FEEDBACK")),
        ("STATUS", n("STATUS")),
        ("AUX/DIAG", n("AUX", "DIAG")),
        ("SYNC/CMD", n("SYNC", "COMMAND")),
        ("bad", Text(str(errors), style="bold red" if errors else "")),
    ]
    return _panel(_kv_table(rows), "frames seen")


# --- the trace ---------------------------------------------------------------------------------
def _axis_rows(rows: list[Text], hi: float, lo: float, unit: str) -> list[Text]:
    """The plot rows with the range's ends written on the left (top, bottom) and the unit."""
    out = []
    for i, row in enumerate(rows):
        if len(rows) == 1:
            label = f"±{max(abs(hi), abs(lo)):.2g}"
        elif i == 0:
            label = f"{hi:+.3g}"
        elif i == len(rows) - 1:
            label = f"{lo:+.3g}"
        elif i == 1:
            label = unit
        else:
            label = ""
        out.append(Text(f"{label:>{_AXIS - 1}} ", style="dim") + row)
    return out


def _trace_rows(state: DashboardState, width: int, height: int) -> list[Text]:
    """Position against reference over the window, the error below it, and u when tall."""
    w = state.window
    t = w["t"]
    t1 = float(t[-1]) if len(t) else state.window_s
    span = (max(0.0, t1 - state.window_s), max(t1, state.window_s))  # fills from the left
    plot_w = max(4, width - _AXIS)
    n_u = height // 4 if height >= 16 else 0
    n_err = max(1, (height - n_u) // 3)
    n_pos = max(1, height - n_u - n_err - (1 if n_u else 0) - 1)
    pos = [Series(t, w["xd"] * 1e3, "white"), Series(t, w["y"] * 1e3, "bold cyan")]
    lo, hi = value_range(pos)
    rows = _axis_rows(braille_plot(pos, plot_w, n_pos, span, (lo, hi)), hi, lo, "mm")
    err = [Series(t, (w["xd"] - w["y"]) * 1e3, "yellow")]
    elo, ehi = value_range(err, include_zero=True)
    rows.append(Text(f"{'':>{_AXIS - 1}} ", style="dim") + Text(
        "error e = x_d − y", style="yellow"))
    rows += _axis_rows(braille_plot(err, plot_w, n_err, span, (elo, ehi), zero_line=True),
                       ehi, elo, "mm")
    if n_u:
        u = [Series(t, w["u"], "green")]
        ulo, uhi = value_range(u, include_zero=True)
        rows.append(Text(f"{'':>{_AXIS - 1}} ", style="dim") + Text(
            "valve voltage u (limits ±24 V)", style="green"))
        rows += _axis_rows(braille_plot(u, plot_w, n_u, span, (ulo, uhi), zero_line=True),
                           uhi, ulo, "V")
    return rows


def _trace(state: DashboardState, width: int, height: int) -> Panel:
    title = Text.assemble(
        f"last {state.window_s:.0f} s: ", ("reference x_d", "white"), " · ",
        ("position y", "bold cyan"))
    rows = _trace_rows(state, width - 4, max(2, height - 2))
    return Panel(Group(*rows), title=title, title_align="left", border_style="blue",
                 padding=(0, 1), height=max(4, height))


# --- the whole screen --------------------------------------------------------------------------
def _alerts(state: DashboardState) -> list[Text]:
    """Full-width lines for what needs the operator's eyes: shown whole, wrapped if long."""
    lines = []
    if state.lost > 0:
        lines.append(Text(f"WARNING: the dashboard fell behind, {state.lost} records lost "
                          "(statistics skip them; the recorder has its own reader)",
                          style="bold red"))
    if state.host_lost:
        lines.append(Text("host process is gone: the run ended without DONE", style="bold red"))
    trip = state.meta.get("last_trip")
    if trip:
        cause = trip.get("cause", str(trip)) if isinstance(trip, dict) else str(trip)
        lines.append(Text("trip: ", style="bold red") + Text(cause, style="red"))
    stop = state.meta.get("stop_reason")
    if stop and stop != state.meta.get("last_trip"):
        lines.append(Text("stopped: ", style="bold") + Text(str(stop)))
    return lines


def _footer(state: DashboardState) -> Text:
    if state.stop_requested and state.run_state not in ("DONE",):
        return Text("stop requested — waiting for the host to stop safely", style="bold yellow")
    keys = state.keys if state.run_state != "DONE" else "run over"
    return Text(keys, style="dim", no_wrap=True, overflow="ellipsis")


def panel_rows(tall: bool) -> int:
    """Rows inside each panel: the less urgent sixth row only on a tall terminal."""
    return 6 if tall else 5


def _panel_rows(state: DashboardState, width: int, tall: bool) -> list[Table]:
    """The six panels: one row on a wide terminal, two rows of three otherwise."""
    last = state.last
    columns = 6 if width >= WIDE else 3
    inner = width // columns - 4
    rows = panel_rows(tall)
    panels = [_tracking(state, last), _valve(state, last, inner),
              _hydraulics(state, last, tall),
              _status(state) if state.status else _timing(state),
              _bus(state, last, inner),
              _frames(state) if state.status else _interlocks(state, last)]
    for panel in panels:
        panel.height = rows + 2
    grids = []
    for start in range(0, 6, columns):
        grid = Table.grid(expand=True)
        for _ in range(columns):
            grid.add_column(ratio=1)
        grid.add_row(*panels[start:start + columns])
        grids.append(grid)
    return grids


class Dashboard:
    """The dashboard of one state, laid out on the console's width and height."""

    def __init__(self, state: DashboardState) -> None:
        self.state = state

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        width = options.max_width
        height = options.height or options.max_height or console.height
        state = self.state
        top = [_header(state, state.last, width), *_alerts(state)]
        tall = height >= TALL
        grids = _panel_rows(state, width, tall)
        bottom: list[RenderableType] = [*grids, _footer(state)]
        # The panels' height is fixed; only the alerts (wrapped text) need measuring.
        alerts = sum(len(text.wrap(console, width)) for text in top[1:])
        used = 1 + alerts + len(grids) * (panel_rows(tall) + 2) + 1
        yield from top
        yield _trace(state, width, max(4, height - used))
        yield from bottom


def render(state: DashboardState) -> RenderableType:
    """The whole dashboard for ``state`` (lays itself out on the console it is printed on)."""
    return Dashboard(state)
