"""The run's summary as a type: what `summary.json` holds, built here and read back from it.

`summary.json` is read by other tools (rig runs, rig compare, bench commands, tools/soak, the
operator's own scripts), so its keys and words do not change; `RunSummary` is that document
with attributes: `to_dict()` gives the JSON exactly, `RunSummary.read(path)` / `from_dict()`
read it back. The only keys this type added are `safety.stop_kind` (a rig.host.outcome.StopKind
value, or null), `safety.stop_signal` (the number of the signal that stopped the run, or
null), `safety.oscillation_peak_m` (the oscillation detector's largest statistic) and
`safety.near_misses` (the interlocks the run came near without tripping them).

Reading is tolerant: a summary cut short (the minimal one a run writes when building the full
one failed, one of an older version, a nested table missing keys) reads without error, every
missing field None; only a file that is not a JSON object at all (e.g. cut mid-text, which the
run's atomic write never leaves) is a SummaryError. A document read and written back is the
document read: keys read as null stay null, keys this type does not know are kept (`extra`),
keys absent stay absent. A summary built here writes every field, null when unknown, except
the few that appear only when they apply (`_optional`: `helpers`, `exception`, `metrics.step`,
`recording.problem`, ...).
"""

from __future__ import annotations

import functools
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass, fields
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import numpy as np

from rig import __version__
from rig.errors import RigError
from rig.host.rundir import RunFileError, read_json_object
from rig.metrics import MetricsError, RunMetrics
from rig.protocol.fingerprint import describe

if TYPE_CHECKING:  # the builder's arguments; a reader of summaries needs none of them
    from rig.config import Experiment
    from rig.host.client import ConditionerClient
    from rig.host.cycle import Cycle
    from rig.host.outcome import RunOutcome, StopKind
    from rig.host.safety import Interlocks
    from rig.host.scheduler import Scheduler

D = TypeVar("D", bound="_Doc")


class SummaryError(RigError):
    """A summary file that cannot be read at all (missing, not JSON, not a JSON object)."""


def clean(value: Any) -> Any:
    """JSON-safe: NaN and infinities become null, numpy scalars plain numbers, paths text."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, Path):
        return str(value)
    return value


class _Doc:
    """A JSON table with attributes (the dataclasses below): read, written, round-tripped.

    A field's key is its name unless `_keys` says otherwise; a field typed as another table
    (`Timing | None`, `list[Trip] | None`) is read as one; a field in `_optional` is left out
    of a table built here while it is unset (it appears only when it applies).
    """

    _keys: ClassVar[dict[str, str]] = {}
    _optional: ClassVar[frozenset[str]] = frozenset()
    # The keys of the document it was read from (None: built here), and the keys it held that
    # this type does not know: both kept so that writing it back gives the document read.
    _present: frozenset[str] | None = None
    _extra: dict[str, Any] = {}  # noqa: RUF012 (replaced, never mutated)

    @classmethod
    def from_dict(cls: type[D], doc: Any) -> D:
        """The table `doc` (anything else reads as an empty one); missing keys are None."""
        doc = doc if isinstance(doc, Mapping) else {}
        values: dict[str, Any] = {}
        layout = _layout(cls)
        for name, (key, kind, many) in layout.items():
            if key in doc:
                values[name] = _read(kind, many, doc[key])
        obj = cls(**values)
        keys = {key for key, _, _ in layout.values()}
        obj._present = frozenset(k for k in doc if k in keys)
        obj._extra = {str(k): v for k, v in doc.items() if k not in keys}
        return obj

    def to_dict(self) -> dict[str, Any]:
        """The JSON table: the document read, or (built here) every field but unset optional
        ones, with nested tables as dicts and non-finite numbers as null."""
        out: dict[str, Any] = {}
        for name, (key, _, _) in _layout(type(self)).items():
            value = getattr(self, name)
            if value is None and not self._writes_none(name, key):
                continue
            out[key] = _write(value)
        out.update(clean(self._extra))
        return out

    def _writes_none(self, name: str, key: str) -> bool:
        """Whether an unset field is written as null: read as such, or built and not optional."""
        return key in self._present if self._present is not None else name not in self._optional

    def at(self, *keys: str) -> Any:
        """The value at a path of JSON keys, None where a key is missing: for tables that name
        their figures by key (rig compare's index tables: `metrics.at("step", "overshoot_pct")`)."""
        node: Any = self
        for key in keys:
            if not isinstance(node, _Doc):
                return None
            names = {k: name for name, (k, _, _) in _layout(type(node)).items()}
            node = getattr(node, names[key]) if key in names else node._extra.get(key)
        return node

    @property
    def extra(self) -> dict[str, Any]:
        """The keys read that this type does not know (kept as read)."""
        return self._extra


@functools.cache
def _layout(cls: type[_Doc]) -> dict[str, tuple[str, type[_Doc] | None, bool]]:
    """Each field of `cls`: its JSON key, the table type it holds (or None), whether a list."""
    hints = typing.get_type_hints(cls)
    layout = {}
    for f in fields(cls):  # type: ignore[arg-type]
        kind, many = None, False
        for arg in typing.get_args(hints[f.name]):  # X | None
            inner = typing.get_args(arg)
            if typing.get_origin(arg) is list and inner and _is_doc(inner[0]):
                kind, many = inner[0], True
            elif _is_doc(arg):
                kind = arg
        layout[f.name] = (cls._keys.get(f.name, f.name), kind, many)
    return layout


def _is_doc(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, _Doc)


def _read(kind: type[_Doc] | None, many: bool, value: Any) -> Any:
    if kind is None:
        return value
    if many:
        return [kind.from_dict(v) for v in value] if isinstance(value, list) else None
    return kind.from_dict(value) if isinstance(value, Mapping) else None


def _write(value: Any) -> Any:
    if isinstance(value, _Doc):
        return value.to_dict()
    if isinstance(value, list):
        return [_write(v) for v in value]
    return clean(value)


@dataclass
class Percentiles(_Doc):
    """One timing histogram's figures, in microseconds (null when nothing was measured)."""

    p50: float | None = None
    p99: float | None = None
    p999: float | None = None
    max: float | None = None
    mean: float | None = None


@dataclass
class Timing(_Doc):
    """The scheduler's deadline monitor, and the cycle's missing feedback and late commands."""

    lateness_us: Percentiles | None = None
    feedback_latency_us: Percentiles | None = None
    compute_us: Percentiles | None = None
    command_offset_us: Percentiles | None = None
    deadline_misses: int | None = None
    miss_fraction: float | None = None
    longest_miss_streak: int | None = None
    skipped_periods: int | None = None
    feedback_missing: int | None = None
    late_commands: int | None = None


@dataclass
class AccelerationMetrics(_Doc):
    """The acceleration-reference indices (m/s²) over the scoring window."""

    _keys: ClassVar[dict[str, str]] = {"m_e_m_s2": "M_e_m_s2"}

    m_e_m_s2: float | None = None
    mu_e_m_s2: float | None = None
    sigma_e_m_s2: float | None = None
    window_s: list[float] | None = None


@dataclass
class StepMetrics(_Doc):
    """A step reference's settling, overshoot and steady-state error (or why not)."""

    _optional: ClassVar[frozenset[str]] = frozenset({
        "settling_time_s", "overshoot_pct", "steady_state_error_mm", "window_s", "error"})

    settling_time_s: float | None = None
    overshoot_pct: float | None = None
    steady_state_error_mm: float | None = None
    window_s: list[float] | None = None
    error: str | None = None


@dataclass
class Metrics(_Doc):
    """The tracking indices of the paper (M_e, μ_e, σ_e in mm) over the scoring window; empty
    when no cycle ran, only `error` when they could not be computed."""

    _keys: ClassVar[dict[str, str]] = {"m_e_mm": "M_e_mm"}
    _optional: ClassVar[frozenset[str]] = frozenset({
        "m_e_mm", "mu_e_mm", "sigma_e_mm", "window_s", "acceleration", "step", "error"})

    m_e_mm: float | None = None
    mu_e_mm: float | None = None
    sigma_e_mm: float | None = None
    window_s: list[float] | None = None
    acceleration: AccelerationMetrics | None = None
    step: StepMetrics | None = None
    error: str | None = None


@dataclass
class Saturation(_Doc):
    cycles: int | None = None
    fraction: float | None = None


@dataclass
class BusCounters(_Doc):
    """The host's link and client counters of the run."""

    tx_frames: int | None = None
    rx_frames: int | None = None
    tx_errors: int | None = None
    tx_buffer_full: int | None = None
    error_frames: int | None = None
    crc_errors: int | None = None
    counter_errors: int | None = None
    dlc_errors: int | None = None
    unknown_ids: int | None = None
    stale_feedback: int | None = None
    foreign_host_frames: int | None = None
    encode_refused: int | None = None


@dataclass
class ConditionerReport(_Doc):
    """What the conditioner reported: its state after the stop, versions, its own counters."""

    state: str | None = None
    state_from: str | None = None
    enabled_after_stop: bool | None = None
    fault: str | None = None
    protocol_version: int | None = None
    contract_fingerprint: str | None = None
    firmware: str | None = None
    watchdog_trips: int | None = None
    heartbeats: int | None = None
    crc_errors_seen: int | None = None
    counter_errors_seen: int | None = None
    late_commands_seen: int | None = None


@dataclass
class Contract(_Doc):
    """The host's frame contract: its DBC, protocol version and fingerprint."""

    dbc: str | None = None
    protocol_version: int | None = None
    fingerprint: str | None = None


@dataclass
class Trip(_Doc):
    """One interlock trip (rig.host.safety.Trip as the summary has it)."""

    name: str | None = None
    cycle: int | None = None
    time_s: float | None = None
    value: float | None = None
    limit: float | None = None
    action: str | None = None
    cause: str | None = None


@dataclass
class Safety(_Doc):
    """Why the run stopped (null: it completed), the kind of that stop, and every trip."""

    stop_reason: str | None = None
    stop_kind: str | None = None  # a rig.host.outcome.StopKind value
    trips: list[Trip] | None = None
    stop_signal: int | None = None  # SIGINT, SIGTERM: what stopped a "signal" stop
    # The oscillation detector's largest statistic in the run [m rms]: how near a loop that
    # completed came to the limit-cycle interlock, which no other figure of a run shows.
    oscillation_peak_m: float | None = None
    # Interlocks the run came near without tripping them (rig.host.safety.NEAR_MISS), one
    # line each; kept apart from `warnings`, which readers take as the pre-run feasibility.
    near_misses: list[str] | None = None


@dataclass
class Recording(_Doc):
    """The recorder's report (its recording.json) and what the host concluded from it."""

    _optional: ClassVar[frozenset[str]] = frozenset({
        "dashboard_exit", "status", "end", "cycles_recorded", "first_seq", "last_seq",
        "lost_records", "frames_recorded", "frames_lost", "frames_late", "channel", "files",
        "error", "recording_json", "recorder_exit", "complete", "problem"})

    dashboard_exit: int | None = None
    status: str | None = None
    end: str | None = None
    cycles_recorded: int | None = None
    first_seq: int | None = None
    last_seq: int | None = None
    lost_records: int | None = None
    frames_recorded: int | None = None
    frames_lost: int | None = None
    frames_late: int | None = None
    channel: str | None = None
    files: dict[str, str] | None = None
    error: str | None = None
    recording_json: str | None = None  # "missing" / "unreadable"
    recorder_exit: int | None = None
    complete: bool | None = None
    problem: str | None = None


@dataclass
class Realtime(_Doc):
    """The real-time set-up: what was applied and refused (or why it was skipped)."""

    _optional: ClassVar[frozenset[str]] = frozenset({"enabled", "skipped"})

    applied: list[str] | None = None
    refused: list[str] | None = None
    enabled: bool | None = None
    skipped: str | None = None


@dataclass
class LastCommand(_Doc):
    """The last COMMAND frame on the bus, decoded (or why it could not be)."""

    _keys: ClassVar[dict[str, str]] = {"voltage_v": "voltage_V"}
    _optional: ClassVar[frozenset[str]] = frozenset({
        "voltage_v", "enable", "fault_clear", "counter", "undecodable", "data"})

    voltage_v: float | None = None
    enable: bool | None = None
    fault_clear: bool | None = None
    counter: int | None = None
    undecodable: str | None = None
    data: str | None = None


@dataclass
class RunSummary(_Doc):
    """One run's summary.json."""

    _optional: ClassVar[frozenset[str]] = frozenset({
        "helpers", "emulator_failure", "exception", "traceback_file", "stop_problems"})

    rig_version: str | None = None
    experiment: str | None = None
    controller: str | None = None
    gain_set: str | None = None
    trajectory: str | None = None
    plant: str | None = None
    model: str | None = None
    bus: str | None = None
    mode: str | None = None
    started: str | None = None
    duration_s: float | None = None
    requested_duration_s: float | None = None
    cycles: int | None = None
    metrics: Metrics | None = None
    saturation: Saturation | None = None
    timing: Timing | None = None
    bus_counters: BusCounters | None = None
    conditioner: ConditionerReport | None = None
    contract: Contract | None = None
    safety: Safety | None = None
    warnings: list[str] | None = None
    recording: Recording | None = None
    realtime: Realtime | None = None
    last_command: LastCommand | None = None
    run_dir: str | None = None
    exit: str | None = None  # RunOutcome.exit: "completed" or "stopped: <reason>"
    helpers: dict[str, str] | None = None
    emulator_failure: str | None = None
    exception: str | None = None
    traceback_file: str | None = None
    stop_problems: list[str] | None = None

    @property
    def completed(self) -> bool:
        """Whether the run ran its duration (the CLI's exit status 0)."""
        return self.exit == "completed"

    @property
    def stop_reason(self) -> str | None:
        return self.safety.stop_reason if self.safety is not None else None

    @property
    def started_at(self) -> datetime | None:
        """`started` as an aware time (None when missing or not an ISO time). rig writes it
        with its UTC offset; one without (another tool's, or edited by hand) is taken as local
        time: naive and aware times cannot be compared, and `rig runs` sorts by it."""
        try:
            started = datetime.fromisoformat(self.started) if self.started else None
        except (TypeError, ValueError):
            return None
        return started if started is None or started.tzinfo else started.astimezone()

    def warn(self, *texts: str) -> None:
        """Add warnings (after the ones it has)."""
        self.warnings = [*(self.warnings or []), *texts]

    @classmethod
    def read(cls, path: Path) -> RunSummary:
        """The summary file at `path`; SummaryError (one line) when it is not a JSON object."""
        try:
            doc = read_json_object(Path(path))
        except OSError as exc:
            raise SummaryError(f"{path}: cannot read: {exc.strerror or exc}") from None
        except RunFileError as exc:
            raise SummaryError(str(exc)) from None
        return cls.from_dict(doc)


# ---------------------------------------------------------------------- building (rig run)
@dataclass(frozen=True)
class RunFacts:
    """What a run is, fixed before its first cycle: the summary's identity."""

    experiment: Experiment
    controller: str
    plant: str | None  # the embedded emulator's plant; None when another node is the rig
    model: str
    bus: str
    lockstep: bool
    requested_duration_s: float
    run_dir: Path
    realtime_enabled: bool


def stop_fields(outcome: RunOutcome) -> dict[str, Any]:
    """`build_summary`'s stop_reason, stop_kind, stop_signal and exit for a run's outcome."""
    reason = outcome.reason
    return {"stop_reason": None if reason is None else reason.text,
            "stop_kind": None if reason is None else reason.kind,
            "stop_signal": None if reason is None else reason.signum, "exit": outcome.exit}


def build_summary(facts: RunFacts, *, started: datetime, scheduler: Scheduler, cycle: Cycle,
                  interlocks: Interlocks, driver: ConditionerClient, scored: RunMetrics,
                  cycles: int, recording: dict[str, Any], last: dict[str, Any],
                  warnings: list[str], realtime: dict[str, Any] | None,
                  stop_reason: str | None, stop_kind: StopKind | None,
                  stop_signal: int | None, exit: str) -> RunSummary:
    """The summary of a run that ran `cycles` cycles (`scored` has seen all of them); `last` is
    rig.host.stopstate.last_frames' reading of the frames after the safe stop ({} if none)."""
    exp = facts.experiment
    return RunSummary(
        rig_version=__version__, experiment=exp.name, controller=facts.controller,
        gain_set=exp.gain_set, trajectory=exp.trajectory.get("kind"), plant=facts.plant,
        model=facts.model, bus=facts.bus, mode="lockstep" if facts.lockstep else "realtime",
        started=started.isoformat(), duration_s=round(cycles * scheduler.period, 6),
        requested_duration_s=facts.requested_duration_s, cycles=cycles,
        metrics=metrics_of(scored, cycles),
        saturation=Saturation(scored.saturated, scored.saturated_fraction),
        timing=Timing.from_dict(clean({**scheduler.monitor.summary(),
                                       "feedback_missing": cycle.feedback_missing,
                                       "late_commands": cycle.late_commands})),
        bus_counters=bus_counters_of(driver), conditioner=conditioner_of(driver, last),
        contract=Contract(str(driver.protocol.path), driver.protocol.version,
                          describe(driver.protocol.fingerprint)),
        safety=Safety(stop_reason, None if stop_kind is None else stop_kind.value,
                      [Trip.from_dict(clean(t)) for t in interlocks.summary()], stop_signal,
                      clean(interlocks.oscillation.peak()), interlocks.near_misses()),
        warnings=list(warnings),
        recording=Recording.from_dict(clean(recording)),
        realtime=Realtime.from_dict(clean(realtime or {
            "applied": [], "refused": [], "enabled": facts.realtime_enabled,
            **({"skipped": "lockstep"} if facts.lockstep and facts.realtime_enabled else {})})),
        last_command=(None if last.get("last_command") is None
                      else LastCommand.from_dict(clean(last["last_command"]))),
        run_dir=str(facts.run_dir), exit=exit)


def metrics_of(scored: RunMetrics, cycles: int) -> Metrics:
    """The tracking indices; none when no cycle ran; the error when they cannot be computed
    (the summary must be written whatever the run was)."""
    if not cycles:
        return Metrics.from_dict({})
    try:
        return Metrics.from_dict(clean(scored.result()))
    except MetricsError as exc:
        return Metrics.from_dict({"error": str(exc)})


def bus_counters_of(driver: ConditionerClient) -> BusCounters:
    return BusCounters.from_dict(driver.bus_counters())


def conditioner_of(driver: ConditionerClient, last: dict[str, Any]) -> ConditionerReport:
    """What the conditioner itself last reported after the safe stop began (the driver's state
    is the last STATUS, sent every 100 ms: often from before it), and its own counters."""
    return ConditionerReport.from_dict(driver.conditioner_report(last))


def report_helpers(summary: RunSummary, lost: dict[str, int | None], *, record: bool,
                   dashboard: bool) -> str | None:
    """Say in the summary what became of the recorder and the dashboard; returns the warning
    to print when the recording is incomplete.

    Neither is a safety function, so neither ends the run: the cycle, the interlocks and the
    safe stop do not depend on them, and the metrics come from the host's own trace. A
    dashboard that dies leaves the run without a view; a recorder that dies (or a full disk)
    leaves it without its files. The run goes on to its end either way and the summary's
    `recording.complete` / `helpers` / `warnings` say what is missing and why.
    """
    helpers: dict[str, str] = {}
    for name, wanted in (("recorder", record), ("dashboard", dashboard)):
        if name in lost:
            helpers[name] = f"lost: exited with code {lost[name]} during the run (the run went on)"
        elif wanted:
            helpers[name] = "ok"
    summary.helpers = helpers
    if not record:
        return None
    rec = summary.recording if summary.recording is not None else Recording()
    summary.recording = rec
    n = summary.cycles
    recorded = rec.cycles_recorded or 0
    lapped = 0 if rec.lost_records is None else rec.lost_records
    problem = None
    if "recorder" in lost:
        problem = f"recorder {helpers['recorder']}"
    elif rec.status != "done":
        error = f": {rec.error}" if rec.error else ""
        problem = f"recorder {rec.status or 'did not report'}{error}"
    elif recorded != n or rec.lost_records:
        problem = f"{recorded} of {n} cycles recorded, {lapped} lapped in the ring"
    rec.complete = problem is None
    if problem is None:
        return None
    rec.problem = f"{problem} ({recorded} of {n} cycles recorded)"
    summary.warn(f"recording incomplete: {rec.problem}")
    return f"rig: warning: recording incomplete: {rec.problem}"
