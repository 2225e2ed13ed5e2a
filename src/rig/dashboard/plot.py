"""Braille line plots for the terminal: a pure function from samples to rich Text rows.

A braille character is a 2×4 grid of dots, so a plot of ``width`` × ``height`` cells has
2·width × 4·height pixels: enough resolution to see a 1 Hz sine and its tracking error in a
few terminal rows. Each pixel column draws the vertical extent of its samples joined to the
previous column, so a fast signal stays a continuous line instead of scattered dots.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from rich.text import Text

_BRAILLE = 0x2800
# Dot bit of (pixel column within the cell, pixel row within the cell), rows top to bottom.
_DOT = ((0x01, 0x02, 0x04, 0x40), (0x08, 0x10, 0x20, 0x80))


@dataclass(frozen=True)
class Series:
    """One line of a plot: sample times, values, and the rich style its dots are drawn in."""

    t: np.ndarray
    values: np.ndarray
    style: str


def value_range(series: Sequence[Series], include_zero: bool = False) -> tuple[float, float]:
    """The finite (min, max) over all series, widened when flat; (-1, 1) with no samples."""
    finite = [s.values[np.isfinite(s.values)] for s in series]
    finite = [v for v in finite if len(v)]
    if not finite:
        return -1.0, 1.0
    lo = min(float(v.min()) for v in finite)
    hi = max(float(v.max()) for v in finite)
    if include_zero:
        lo, hi = min(lo, 0.0), max(hi, 0.0)
    if hi - lo < 1e-12:
        pad = max(abs(hi) * 0.05, 1e-9)
        lo, hi = lo - pad, hi + pad
    return lo, hi


def _columns(s: Series, t0: float, t1: float, n_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel column, the min and max of the samples that fall in it (NaN where none)."""
    lo = np.full(n_px, np.nan)
    hi = np.full(n_px, np.nan)
    ok = np.isfinite(s.values) & np.isfinite(s.t)
    if not ok.any() or t1 <= t0:
        return lo, hi
    t, v = s.t[ok], s.values[ok]
    col = np.clip(((t - t0) / (t1 - t0) * n_px).astype(int), 0, n_px - 1)
    order = np.argsort(col, kind="stable")  # time order already, in practice: a no-op
    col, v = col[order], v[order]
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
    lo[col[starts]] = np.minimum.reduceat(v, starts)
    hi[col[starts]] = np.maximum.reduceat(v, starts)
    return lo, hi


def _pixels(s: Series, t_span: tuple[float, float], n_x: int, n_y: int,
            y_range: tuple[float, float], scale: float) -> np.ndarray:
    """The (n_y, n_x) pixels the series inks: each column from its samples' minimum to their
    maximum, stretched to the previous column's middle so the line stays joined."""
    lo, hi = _columns(s, t_span[0], t_span[1], n_x)
    mid = (lo + hi) / 2
    prev = np.r_[np.nan, mid[:-1]]
    a, b = np.fmin(lo, prev), np.fmax(hi, prev)  # fmin/fmax: a NaN neighbour is ignored
    y0, y1 = y_range
    drawn = np.isfinite(lo)
    top = np.round((y1 - np.minimum(np.where(drawn, b, y1), y1)) * scale)
    bottom = np.round((y1 - np.maximum(np.where(drawn, a, y0), y0)) * scale)
    rows = np.arange(n_y)[:, None]
    return (rows >= top[None, :]) & (rows <= bottom[None, :]) & drawn[None, :]


def _cells(pixels: np.ndarray) -> np.ndarray:
    """Pack (4·h, 2·w) pixels into (h, w) braille dot bits."""
    n_y, n_x = pixels.shape
    blocks = pixels.reshape(n_y // 4, 4, n_x // 2, 2)
    cells = np.zeros((n_y // 4, n_x // 2), dtype=np.int64)
    for dx in range(2):
        for dy in range(4):
            cells |= blocks[:, dy, :, dx].astype(np.int64) * _DOT[dx][dy]
    return cells


def braille_plot(
    series: Sequence[Series],
    width: int,
    height: int,
    t_span: tuple[float, float],
    y_range: tuple[float, float],
    zero_line: bool = False,
) -> list[Text]:
    """``height`` Text rows of ``width`` cells: the series over ``t_span`` scaled to ``y_range``.

    Where two series share a cell, the later one's style wins (put the one to read on top
    last). ``zero_line`` draws a dim rule at 0 where it lies inside the range.
    """
    width, height = max(1, width), max(1, height)
    n_x, n_y = 2 * width, 4 * height
    bits = np.zeros((height, width), dtype=np.int64)
    owner = np.full((height, width), -1)
    y0, y1 = y_range
    scale = (n_y - 1) / (y1 - y0) if y1 > y0 else 0.0
    for index, s in enumerate(series):
        cells = _cells(_pixels(s, t_span, n_x, n_y, y_range, scale))
        bits |= cells
        owner[cells != 0] = index
    zero_row = -1
    if zero_line and y0 < 0.0 < y1:
        zero_row = round(y1 * scale) // 4
    styles = [s.style for s in series]
    return [_row(bits[r].tolist(), owner[r].tolist(), styles, r == zero_row)
            for r in range(height)]


def _row(bits: list[int], owner: list[int], styles: list[str], zero: bool) -> Text:
    """One text row, one span per run of cells in the same style (not one per cell)."""
    blank = "·" if zero else " "
    line = Text(no_wrap=True, overflow="crop")
    run, run_owner = [], -2
    for cell, who in zip(bits, owner, strict=True):
        who = who if cell else -1
        if who != run_owner and run:
            line.append("".join(run), style=styles[run_owner] if run_owner >= 0 else "dim")
            run = []
        run_owner = who
        run.append(chr(_BRAILLE + cell) if cell else blank)
    if run:
        line.append("".join(run), style=styles[run_owner] if run_owner >= 0 else "dim")
    return line
