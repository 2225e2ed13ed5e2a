"""Play a recorded run's CAN traffic back onto a bus, with python-can's own player pieces.

``can.LogReader`` parses ``frames.log`` (candump -L, direction kept as R/T) and
``can.MessageSync`` paces the frames by their recorded timestamps, as ``python -m can.player``
does. Replaying only one direction turns a recording into a stand-in for one side: the frames
the host received (``direction="rx"``) replay the conditioner for a host under test, the frames
it sent (``"tx"``) replay the host for a conditioner.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import can

from rig.record.recorder import FRAMES_LOG


class ReplayError(ValueError):
    """The run directory has nothing to replay, or an argument is out of range."""


def _selected(reader: can.LogReader, direction: str, speed: float) -> Iterator[can.Message]:
    """Data frames of the chosen direction, timestamps compressed by ``speed``."""
    t0 = None
    for msg in reader:
        if msg.is_error_frame:
            continue  # a bus cannot be asked to send an error frame
        if (direction == "rx" and not msg.is_rx) or (direction == "tx" and msg.is_rx):
            continue
        if t0 is None:
            t0 = msg.timestamp
        msg.timestamp = t0 + (msg.timestamp - t0) / speed
        # The recorded channel name must not steer the frame: socketcan would send it out of
        # that interface, not the bus given.
        msg.channel = None
        msg.is_rx = False
        yield msg


def replay(
    run_dir: str | Path,
    bus: can.BusABC,
    speed: float = 1.0,
    direction: Literal["all", "rx", "tx"] = "all",
) -> int:
    """Send the run's recorded frames on ``bus`` at their recorded pace / ``speed``.

    Returns the number of frames sent. Error frames are skipped; the receiving side sees the
    frames as received ones, whatever direction they had in the recording.
    """
    path = Path(run_dir) / FRAMES_LOG
    if not path.is_file():
        raise ReplayError(f"{path}: no recorded frames to replay")
    if not speed > 0:
        raise ReplayError(f"replay speed must be > 0, got {speed}")
    if direction not in ("all", "rx", "tx"):
        raise ReplayError(f"replay direction must be all, rx or tx, got {direction!r}")
    sent = 0
    with can.LogReader(path) as reader:
        for msg in can.MessageSync(_selected(reader, direction, speed), timestamps=True):
            bus.send(msg)
            sent += 1
    return sent
