"""Binary layout of the records the cycle publishes: one per cycle, one per CAN frame.

The numpy structured dtypes are the single source of truth; the `struct` formats the cycle
uses to pack a record into shared memory are derived from them, so the writer (``struct``, no
numpy in the 1 ms path) and the readers (numpy, in batches) can never disagree on the layout.
The layouts are little-endian and packed (no padding) so a recorded file is the same bytes on
every machine.

The cycle record is in SI units (m, m/s, m/s², Pa, V, N, s). Times are seconds: ``t`` since
run start, the timing fields are durations.
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Iterable, Mapping

import numpy as np

#: Cycle record fields in order: (name, numpy type). ``Ring.publish`` takes values in this order
#: (the cycle places them by name, through CYCLE_SLOTS).
CYCLE_FIELDS: tuple[tuple[str, str], ...] = (
    ("seq", "<u8"),  # cycle counter k
    ("t", "<f8"),  # s since run start (t_k - t_0)
    ("xd", "<f8"),  # reference position, m
    ("xd1", "<f8"),  # reference velocity, m/s
    ("y", "<f8"),  # measured position, m
    ("x1", "<f8"),  # estimated position, m
    ("x2", "<f8"),  # estimated velocity, m/s
    ("x3", "<f8"),  # estimated acceleration, m/s²
    ("pA", "<f8"),  # chamber A pressure, Pa
    ("pB", "<f8"),  # chamber B pressure, Pa
    ("PL", "<f8"),  # load pressure pA - pB, Pa
    ("u", "<f8"),  # valve voltage applied (after saturation), V
    ("u_raw", "<f8"),  # controller output before saturation, V
    ("sat", "u1"),  # 1 when u was clipped
    ("sigma", "<f8"),  # sliding variable
    ("F_hat", "<f8"),  # ABSMC's estimate of the lumped uncertainty F (ERRATA eq 5), m/s³
    ("f_load", "<f8"),  # true load force when known (emulator / load cell), else NaN, N
    ("lateness", "<f8"),  # wake-up lateness after t_k, s
    ("fb_latency", "<f8"),  # sync sent -> feedback received, s
    ("compute", "<f8"),  # estimate + control + encode time, s
    ("cmd_offset", "<f8"),  # command sent, relative to t_k, s
    ("flags", "<u4"),  # CycleFlag bits
    ("cond_state", "u1"),  # CondState of the conditioner (from its status frame)
    ("cond_fault", "u1"),  # conditioner fault code (DBC value table)
    # cumulative counters since run start
    ("tx_frames", "<u4"),
    ("rx_frames", "<u4"),
    ("crc_errors", "<u4"),
    ("counter_errors", "<u4"),
    ("error_frames", "<u4"),
    ("tx_errors", "<u4"),  # sends the interface refused (ENOBUFS, bus down): Link.tx_errors
    ("deadline_misses", "<u4"),
    ("longest_miss_streak", "<u4"),
    ("feedback_missing", "<u4"),
    ("trips", "<u4"),
)

#: Raw CAN frame record fields. ``timestamp`` is on the time.time() base like python-can's.
FRAME_FIELDS: tuple[tuple[str, object], ...] = (
    ("timestamp", "<f8"),
    ("arbitration_id", "<u4"),
    ("dlc", "u1"),
    ("is_rx", "u1"),  # 1 = received by the host, 0 = sent by the host
    ("is_error", "u1"),  # 1 = error frame
    ("data", ("u1", (8,))),  # payload, zero-padded to 8 bytes (first dlc bytes are valid)
)


class CycleFlag(enum.IntFlag):
    """Per-cycle event bits in the ``flags`` field."""

    FEEDBACK_MISSING = 1 << 0  # no valid feedback k by the deadline; estimator predicted
    DEADLINE_MISS = 1 << 1  # the cycle did not finish within its period
    CRC_ERROR = 1 << 2  # a received frame failed its CRC this cycle
    COUNTER_ERROR = 1 << 3  # a received frame had an unexpected rolling/cycle counter
    SATURATED = 1 << 4  # the valve command was clipped at +-24 V
    INTERLOCK = 1 << 5  # an interlock forced 0 V / disable this cycle


class CondState(enum.IntEnum):
    """Conditioner state as reported in its status frame (``cond_state``)."""

    BOOT = 0
    DISABLED = 1
    ENABLED = 2
    FAULT = 3


def _struct_code(spec: object) -> str:
    """One struct format item for one numpy field spec (scalar or fixed u1 byte array)."""
    if isinstance(spec, tuple):
        base, shape = spec
        if np.dtype(base) != np.dtype("u1") or len(shape) != 1:
            raise ValueError(f"unsupported sub-array field {spec!r}: only u1 byte arrays")
        return f"{shape[0]}s"
    dt = np.dtype(spec)
    codes = {
        "u1": "B",
        "u2": "H",
        "u4": "I",
        "u8": "Q",
        "i1": "b",
        "i2": "h",
        "i4": "i",
        "i8": "q",
        "f4": "f",
        "f8": "d",
    }
    key = f"{dt.kind}{dt.itemsize}"
    if key not in codes:
        raise ValueError(f"unsupported field type {spec!r}")
    return codes[key]


def struct_format(fields: Iterable[tuple[str, object]]) -> str:
    """The little-endian, unpadded struct format of a field list (matches ``np.dtype(fields)``)."""
    return "<" + "".join(_struct_code(spec) for _, spec in fields)


def _spec_of(field_dtype: np.dtype) -> object:
    if field_dtype.subdtype is not None:
        base, shape = field_dtype.subdtype
        return (base.str, shape)
    return field_dtype.str


def struct_for(dtype: np.dtype) -> struct.Struct:
    """The struct that packs one record of ``dtype``; refuses a dtype with padding."""
    fields = [(name, _spec_of(dtype.fields[name][0])) for name in dtype.names]
    st = struct.Struct(struct_format(fields))
    if st.size != dtype.itemsize:
        raise ValueError(f"dtype {dtype} is not packed: itemsize {dtype.itemsize} != {st.size}")
    return st


CYCLE_DTYPE = np.dtype(list(CYCLE_FIELDS))
CYCLE_FORMAT = struct_format(CYCLE_FIELDS)
CYCLE_STRUCT = struct_for(CYCLE_DTYPE)
CYCLE_NAMES: tuple[str, ...] = CYCLE_DTYPE.names
#: Index of each cycle field in a record's values: the cycle fills a preallocated row by these,
#: so its published values are named, never placed by hand in CYCLE_FIELDS' order.
CYCLE_SLOTS: dict[str, int] = {name: i for i, name in enumerate(CYCLE_NAMES)}


def empty_cycle_row() -> list[float | int]:
    """One record's values, each field's zero (0.0 or 0): the row the cycle fills by slot."""
    return [0.0 if CYCLE_DTYPE.fields[name][0].kind == "f" else 0 for name in CYCLE_NAMES]


FRAME_DTYPE = np.dtype(list(FRAME_FIELDS))
FRAME_FORMAT = struct_format(FRAME_FIELDS)
FRAME_STRUCT = struct_for(FRAME_DTYPE)


def make_cycle_records(rows: Iterable[Mapping[str, float]]) -> np.ndarray:
    """Cycle records from plain mappings (e.g. decoded from a bus by ``rig monitor``).

    Missing float fields are NaN and missing integer fields 0, so a source that knows only part
    of the record (a bus monitor has no controller internals) still gives a valid array.
    """
    defaults = tuple(
        math.nan if CYCLE_DTYPE.fields[name][0].kind == "f" else 0 for name in CYCLE_NAMES
    )
    values = [
        tuple(row.get(name, default) for name, default in zip(CYCLE_NAMES, defaults, strict=True))
        for row in rows
    ]
    return np.array(values, dtype=CYCLE_DTYPE)


#: Unit and description of every cycle field, for files read by other tools (MDF4, CSV).
CYCLE_UNITS: dict[str, tuple[str, str]] = {
    "seq": ("", "cycle counter k"),
    "t": ("s", "time since the run's start, t_k - t_0"),
    "xd": ("m", "reference position"),
    "xd1": ("m/s", "reference velocity"),
    "y": ("m", "measured position (calibrated)"),
    "x1": ("m", "estimated position"),
    "x2": ("m/s", "estimated velocity"),
    "x3": ("m/s^2", "estimated acceleration"),
    "pA": ("Pa", "chamber A pressure"),
    "pB": ("Pa", "chamber B pressure"),
    "PL": ("Pa", "load pressure pA - pB"),
    "u": ("V", "valve voltage applied, after saturation"),
    "u_raw": ("V", "controller output before saturation"),
    "sat": ("", "1 when the valve voltage was clipped"),
    "sigma": ("", "sliding variable"),
    "F_hat": ("m/s^3", "ABSMC's estimate of the lumped uncertainty F"),
    "f_load": ("N", "load force (load cell or emulator), NaN when unknown"),
    "lateness": ("s", "wake-up lateness after t_k"),
    "fb_latency": ("s", "SYNC sent to FEEDBACK received"),
    "compute": ("s", "estimate, control and encode time"),
    "cmd_offset": ("s", "COMMAND sent, relative to t_k"),
    "flags": ("", "CycleFlag bits: 1 feedback missing, 2 deadline miss, 4 CRC error, "
                  "8 counter error, 16 saturated, 32 interlock"),
    "cond_state": ("", "conditioner state: 0 BOOT, 1 DISABLED, 2 ENABLED, 3 FAULT"),
    "cond_fault": ("", "conditioner fault code (DBC value table)"),
    "tx_frames": ("", "frames sent since the run's start"),
    "rx_frames": ("", "frames received since the run's start"),
    "crc_errors": ("", "CRC errors since the run's start"),
    "counter_errors": ("", "rolling-counter errors since the run's start"),
    "error_frames": ("", "CAN error frames since the run's start"),
    "tx_errors": ("", "sends the interface refused (ENOBUFS, bus down) since the run's start"),
    "deadline_misses": ("", "deadline misses since the run's start"),
    "longest_miss_streak": ("", "longest run of consecutive deadline misses"),
    "feedback_missing": ("", "cycles without valid feedback since the run's start"),
    "trips": ("", "interlock trips since the run's start"),
}
