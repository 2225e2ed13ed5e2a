"""What the dashboard knows: a pure accumulation of cycle records plus the run's control data.

Kept apart from rendering and from shared memory so the same state serves the live dashboard
(records from the cycle ring), ``rig monitor`` (records decoded from a bus, built with
``rig.record.layout.make_cycle_records``) and tests (records made by hand).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rig.record.layout import CYCLE_DTYPE

#: Records kept for the recent-window statistics at most (5 s at 1 kHz, with margin).
WINDOW_MAX_RECORDS = 8192


@dataclass
class DashboardState:
    """Everything ``render`` shows. Feed it with ``update`` and ``set_control``."""

    window_s: float = 5.0
    run_state: str = "STARTING"
    meta: dict[str, Any] = field(default_factory=dict)
    stop_requested: bool = False
    host_lost: bool = False
    records_seen: int = 0
    lost: int = 0
    max_abs_error: float = 0.0  # M_e so far, m
    sum_abs_error: float = 0.0  # for mu_e, m
    error_samples: int = 0
    saturated: int = 0
    window: np.ndarray = field(default_factory=lambda: np.empty(0, CYCLE_DTYPE))
    # The key hint: only keys that do something where this state is shown.
    keys: str = "s / q / Ctrl-C: safe stop"
    # What a listener decoded from the conditioner's own frames (STATUS, DIAG): state, fault,
    # age_s of the last STATUS, watchdog_trips, crc, counter, late. Empty in a run.
    status: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_records(cls, records: np.ndarray, lost: int = 0, **control: Any) -> DashboardState:
        """A state that has seen ``records`` (and ``lost`` missing ones); ``control`` as in
        ``set_control``."""
        state = cls()
        state.update(records, lost)
        if control:
            state.set_control(**control)
        return state

    def update(self, records: np.ndarray, lost: int = 0) -> None:
        """Account for newly read records (CYCLE_DTYPE) and for records the reader lost."""
        self.lost += int(lost)
        if len(records) == 0:
            return
        if records.dtype != CYCLE_DTYPE:
            raise TypeError(f"dashboard records must be CYCLE_DTYPE, got {records.dtype}")
        self.records_seen += len(records)
        err = np.abs(records["xd"] - records["y"])
        err = err[np.isfinite(err)]
        if len(err):
            self.max_abs_error = max(self.max_abs_error, float(err.max()))
            self.sum_abs_error += float(err.sum())
            self.error_samples += len(err)
        self.saturated += int(np.count_nonzero(records["sat"]))
        window = np.concatenate((self.window, records))[-WINDOW_MAX_RECORDS:]
        self.window = window[window["t"] >= window["t"][-1] - self.window_s]

    def set_control(
        self,
        run_state: str | None = None,
        meta: dict[str, Any] | None = None,
        stop_requested: bool | None = None,
        host_lost: bool | None = None,
    ) -> None:
        """Take the run state / metadata / stop flag from the control block (or a monitor)."""
        if run_state is not None:
            self.run_state = run_state
        if meta is not None:
            self.meta = meta
        if stop_requested is not None:
            self.stop_requested = stop_requested
        if host_lost is not None:
            self.host_lost = host_lost

    def set_status(self, **status: Any) -> None:
        """Take what a listener decoded from the conditioner's STATUS / DIAG frames."""
        self.status.update(status)

    # --- derived values (render reads these) --------------------------------------------
    @property
    def last(self) -> np.void | None:
        return self.window[-1] if len(self.window) else None

    @property
    def mean_abs_error(self) -> float:
        """mu_e over the records seen, m (NaN before any)."""
        return self.sum_abs_error / self.error_samples if self.error_samples else float("nan")

    @property
    def saturation_share(self) -> float:
        return self.saturated / self.records_seen if self.records_seen else 0.0

    @property
    def window_saturation_share(self) -> float:
        return float(np.mean(self.window["sat"] != 0)) if len(self.window) else 0.0

    def percentiles(self, name: str, qs: tuple[float, ...] = (50, 99)) -> tuple[float, ...]:
        """Percentiles and max of a field over the recent window, NaN when empty."""
        values = self.window[name]
        values = values[np.isfinite(values)]
        if len(values) == 0:
            return tuple(float("nan") for _ in (*qs, 0))
        return (*(float(v) for v in np.percentile(values, qs)), float(values.max()))

    def increase(self, counter: str, span_s: float = 1.0) -> int:
        """How much a cumulative counter rose over the last ``span_s`` (0 if not recorded)."""
        w = self.window
        if len(w) < 2 or counter not in (w.dtype.names or ()):
            return 0
        recent = w[w["t"] >= w["t"][-1] - span_s]
        return int(recent[counter][-1]) - int(recent[counter][0])

    def rate(self, counter: str, span_s: float = 1.0) -> float:
        """Per-second increase of a cumulative counter over the last ``span_s`` of run time."""
        w = self.window
        if len(w) < 2:
            return float("nan")
        recent = w[w["t"] >= w["t"][-1] - span_s]
        dt = float(recent["t"][-1] - recent["t"][0])
        if dt <= 0:
            return float("nan")
        return (int(recent[counter][-1]) - int(recent[counter][0])) / dt
