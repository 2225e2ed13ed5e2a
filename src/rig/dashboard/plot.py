"""Braille line plots for the terminal: a pure function from samples to rich Text rows.

A braille character is a 2×4 grid of dots, so a plot of ``width`` × ``height`` cells has
2·width × 4·height pixels: enough resolution to see a 1 Hz sine and its tracking error in a
few terminal rows. Each pixel column draws the vertical extent of its samples joined to the
previous column, so a fast signal stays a continuous line instead of scattered dots.
"""

from __future__ import annotations

import math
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
    np.fmin.at(lo, col, v)
    np.fmax.at(hi, col, v)
    return lo, hi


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
    bits = np.zeros((height, width), dtype=np.int32)
    owner = np.full((height, width), -1)
    y0, y1 = y_range
    scale = (n_y - 1) / (y1 - y0) if y1 > y0 else 0.0
    for index, s in enumerate(series):
        lo, hi = _columns(s, t_span[0], t_span[1], n_x)
        prev = math.nan
        for x in range(n_x):
            if math.isnan(lo[x]):
                prev = math.nan
                continue
            a, b = lo[x], hi[x]
            if not math.isnan(prev):
                a, b = min(a, prev), max(b, prev)
            prev = (lo[x] + hi[x]) / 2
            top = round((y1 - min(b, y1)) * scale)
            bottom = round((y1 - max(a, y0)) * scale)
            for py in range(max(0, top), min(n_y - 1, bottom) + 1):
                bits[py // 4, x // 2] |= _DOT[x % 2][py % 4]
                owner[py // 4, x // 2] = index
    zero_row = -1
    if zero_line and y0 < 0.0 < y1:
        zero_row = round(y1 * scale) // 4
    rows = []
    for r in range(height):
        line = Text(no_wrap=True, overflow="crop")
        for c in range(width):
            if bits[r, c]:
                line.append(chr(_BRAILLE + int(bits[r, c])), style=series[owner[r, c]].style)
            elif r == zero_row:
                line.append("·", style="dim")
            else:
                line.append(" ")
        rows.append(line)
    return rows
