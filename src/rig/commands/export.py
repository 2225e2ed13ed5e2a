"""`rig export RUN_DIR --format mf4|blf|asc|csv`: a run folder in the files the bench world opens.

A test bench keeps its measurements in ASAM MDF4 (Vector CANape, ETAS INCA, NI DIAdem and
asammdf's own viewer open it) and its raw CAN traffic in Vector BLF or ASC. The run folder keeps
what rig writes fastest and safest under faults (cycles.npy, candump text); this converts it
afterwards, never during a run:

- ``mf4``: every cycle channel with its unit and description in one channel group (asammdf), and
  the raw CAN frames as an ASAM bus-logging group (``CAN_DataFrame`` / ``CAN_ErrorFrame``, the
  structure python-can's MF4Reader and CANape read); compressed.
- ``blf``, ``asc``: the raw frames through python-can's own writers.
- ``csv``: the cycle records, one row per cycle, the unit in each column's header.

Times in the MF4 file are seconds from the run's start (summary.json's ``started``); the raw
frames keep their absolute times in BLF and ASC.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from datetime import datetime, timezone
from pathlib import Path

import can
import numpy as np

from rig.errors import RigError
from rig.host.rundir import RunFolder
from rig.record.layout import CYCLE_UNITS
from rig.record.recorder import CYCLES_FILE, FRAMES_LOG

FORMATS = ("mf4", "blf", "asc", "csv")
SUFFIX = {"mf4": ".mf4", "blf": ".blf", "asc": ".asc", "csv": ".csv"}
# Bus-logging record of the ASAM MDF4 CAN standard (the fields CANape and python-can read).
CAN_FRAME_DTYPE = np.dtype([
    ("CAN_DataFrame.BusChannel", "<u1"), ("CAN_DataFrame.ID", "<u4"),
    ("CAN_DataFrame.IDE", "<u1"), ("CAN_DataFrame.DLC", "<u1"),
    ("CAN_DataFrame.DataLength", "<u1"), ("CAN_DataFrame.DataBytes", "(8,)u1"),
    ("CAN_DataFrame.Dir", "<u1"),
])
CAN_ERROR_DTYPE = np.dtype([
    ("CAN_ErrorFrame.BusChannel", "<u1"), ("CAN_ErrorFrame.ID", "<u4"),
    ("CAN_ErrorFrame.IDE", "<u1"), ("CAN_ErrorFrame.Dir", "<u1"),
])


class ExportError(RigError):
    """A run folder that cannot be exported, or an export that cannot be written."""


def _load_cycles(run_dir: Path) -> np.ndarray:
    path = run_dir / CYCLES_FILE
    try:
        return np.load(path, mmap_mode="r", allow_pickle=False)
    except FileNotFoundError:
        raise ExportError(f"{path}: no such file (is {run_dir} a run folder?)") from None
    except (OSError, ValueError) as exc:
        raise ExportError(f"{path}: not a readable cycle record: {exc}") from None


def _frames(run_dir: Path) -> Iterator[can.Message]:
    path = run_dir / FRAMES_LOG
    if not path.is_file():
        raise ExportError(f"{path}: no such file (is {run_dir} a run folder?)")
    try:
        yield from can.LogReader(path)
    except (OSError, ValueError) as exc:
        raise ExportError(f"{path}: unreadable candump line: {exc}") from None


def _started(run_dir: Path, first_frame: float | None) -> datetime:
    """The run's start: the summary's `started`, else the first frame's time, else now."""
    try:
        text = RunFolder(run_dir).read_json(RunFolder.SUMMARY)["started"]
        return datetime.fromisoformat(text)
    except (OSError, ValueError, KeyError, TypeError):
        if first_frame is not None:
            return datetime.fromtimestamp(first_frame, timezone.utc)
        return datetime.now(timezone.utc)


def _bus_records(messages: list[can.Message], t0: float) -> tuple[np.ndarray, ...]:
    """The ASAM bus-logging records and their times (s from t0), data and error frames apart."""
    data = [m for m in messages if not m.is_error_frame]
    errors = [m for m in messages if m.is_error_frame]
    frames = np.zeros(len(data), dtype=CAN_FRAME_DTYPE)
    frames["CAN_DataFrame.ID"] = [m.arbitration_id for m in data]
    frames["CAN_DataFrame.IDE"] = [m.is_extended_id for m in data]
    frames["CAN_DataFrame.DLC"] = [m.dlc for m in data]
    frames["CAN_DataFrame.DataLength"] = [len(m.data) for m in data]
    frames["CAN_DataFrame.Dir"] = [0 if m.is_rx else 1 for m in data]  # 0 Rx, 1 Tx
    payload = frames["CAN_DataFrame.DataBytes"]
    for i, m in enumerate(data):
        payload[i, : len(m.data)] = np.frombuffer(bytes(m.data), dtype=np.uint8)
    err = np.zeros(len(errors), dtype=CAN_ERROR_DTYPE)
    err["CAN_ErrorFrame.ID"] = [m.arbitration_id for m in errors]
    err["CAN_ErrorFrame.Dir"] = [0 if m.is_rx else 1 for m in errors]

    def times(ms: list[can.Message]) -> np.ndarray:
        return np.array([m.timestamp - t0 for m in ms], dtype="<f8")

    return frames, times(data), err, times(errors)


def write_mf4(run_dir: Path, out: Path) -> Path:
    """Cycle channels and the raw CAN frames in one ASAM MDF 4.10 file; returns the file
    asammdf wrote (it makes the suffix .mf4: `--out run.bin` is written as run.mf4)."""
    try:
        from asammdf import MDF, Signal
        from asammdf.blocks.source_utils import Source
    except ImportError:
        raise ExportError("mf4 export needs asammdf: pip install 'rig[export]'") from None
    cycles = _load_cycles(run_dir)
    messages = list(_frames(run_dir))
    started = _started(run_dir, messages[0].timestamp if messages else None)
    t0 = started.timestamp()
    mdf = MDF(version="4.10")
    mdf.header.start_time = started
    t = np.ascontiguousarray(cycles["t"], dtype="<f8")
    mdf.append([
        Signal(np.ascontiguousarray(cycles[name]), t, name=name, unit=unit, comment=text)
        for name, (unit, text) in CYCLE_UNITS.items() if name != "t"
    ], acq_name="rig cycle", comment="one record per enabled 1 ms cycle, SI units")
    bus = Source(name="CAN", path="CAN", comment="the host's bus",
                 source_type=Source.SOURCE_BUS, bus_type=Source.BUS_TYPE_CAN)
    frames, ft, errors, et = _bus_records(messages, t0)
    for name, samples, times in (("CAN_DataFrame", frames, ft), ("CAN_ErrorFrame", errors, et)):
        if len(samples):
            mdf.append(Signal(samples, times, name=name, source=bus), acq_name="CAN",
                       acq_source=bus)
    written = Path(mdf.save(out, overwrite=True, compression=2))
    mdf.close()
    return written


def write_frames(run_dir: Path, out: Path, fmt: str) -> None:
    """The raw frames through python-can's BLF or ASC writer."""
    writer_class = can.BLFWriter if fmt == "blf" else can.ASCWriter
    with writer_class(out) as writer:
        for message in _frames(run_dir):
            writer.on_message_received(message)


def write_csv(run_dir: Path, out: Path, chunk: int = 10_000) -> None:
    """The cycle records as CSV; every column's header names its unit, e.g. `y [m]`."""
    cycles = _load_cycles(run_dir)
    names = cycles.dtype.names
    header = [f"{n} [{CYCLE_UNITS[n][0]}]" if CYCLE_UNITS.get(n, ("",))[0] else n for n in names]
    with out.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        for start in range(0, len(cycles), chunk):
            writer.writerows(np.asarray(cycles[start:start + chunk]).tolist())


def export_run(run_dir: Path, fmt: str, out: Path | None = None) -> Path:
    """Write the run folder's data in `fmt`; returns the file written (default in the folder)."""
    if fmt not in FORMATS:
        raise ExportError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    if not run_dir.is_dir():
        raise ExportError(f"{run_dir}: not a run folder")
    target = out if out is not None else run_dir / f"{run_dir.name}{SUFFIX[fmt]}"
    try:
        if fmt == "mf4":  # asammdf gives the file its .mf4 suffix: say the name it wrote
            target = write_mf4(run_dir, target)
        elif fmt == "csv":
            write_csv(run_dir, target)
        else:
            write_frames(run_dir, target, fmt)
    except OSError as exc:
        raise ExportError(f"{target}: cannot write: {exc.strerror or exc}") from None
    return target


def add_subparser(subparsers) -> None:
    """`rig export` on the command line."""
    parser = subparsers.add_parser("export", help="a run folder as MDF4, BLF, ASC or CSV")
    parser.add_argument("run_dir")
    parser.add_argument("--format", required=True, choices=FORMATS,
                        help="mf4: cycle channels + raw CAN (needs rig[export]); blf/asc: raw "
                             "CAN; csv: cycle channels")
    parser.add_argument("--out", help="file to write (default: RUN_DIR/<run name>.<format>)")
    parser.set_defaults(func=_cmd_export)


def _cmd_export(args) -> int:
    path = export_run(Path(args.run_dir), args.format, Path(args.out) if args.out else None)
    print(path)
    return 0
