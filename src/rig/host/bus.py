"""Open a python-can bus from a rig profile and turn its failures into counted events.

python-can reports a full transmit queue (ENOBUFS on SocketCAN), a bus that went down and a
closed interface as CanOperationError / CanError, and bus-off and bus errors as error frames. In
the cycle none of these may surface as a traceback: `Link.send` counts the failure and reports
False, `Link.recv` counts error frames, and the driver decides, against limits, when to stop.
"""

from __future__ import annotations

import contextlib
import errno
from collections.abc import Callable

import can

from rig.config import BusSettings
from rig.errors import BusError


def open_bus(settings: BusSettings, receive_own_messages: bool = False,
             source: object = None) -> can.BusABC:
    """Open the bus the profile names; failure is a one-line BusError naming it (and the
    profile it came from, when `source` says which)."""
    kwargs = dict(settings.options)
    if settings.interface not in ("virtual", "socketcan"):
        kwargs.setdefault("bitrate", settings.bitrate)
    if settings.interface == "virtual":
        kwargs.setdefault("receive_own_messages", receive_own_messages)
    try:
        return can.Bus(interface=settings.interface, channel=settings.channel, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        where = f"{source}: " if source is not None else ""
        raise BusError(f"{where}bus {settings.describe()}: cannot open: {reason}") from None


class Link:
    """A bus with the counters the driver and the dashboard need; never raises in send/recv."""

    def __init__(
        self, bus: can.BusABC, tap: Callable[[can.Message, bool], None] | None = None
    ) -> None:
        self.bus = bus
        # Sees every frame sent (False) and received (True), error frames included: the raw log.
        self.tap = tap
        self.tx_frames = 0
        self.rx_frames = 0
        self.tx_errors = 0
        self.tx_buffer_full = 0
        self.error_frames = 0
        self.bus_down = False
        self.last_error = ""

    def send(self, message: can.Message) -> bool:
        """Send one frame; False (and counted) when the interface refuses it."""
        try:
            self.bus.send(message)
        except can.CanOperationError as exc:
            self.tx_errors += 1
            if exc.error_code == errno.ENOBUFS or "buffer" in str(exc).lower():
                self.tx_buffer_full += 1
            elif exc.error_code in (errno.ENETDOWN, errno.ENODEV, errno.EBADF):
                self.bus_down = True
            self.last_error = " ".join(str(exc).split())
            return False
        except (can.CanError, OSError) as exc:
            self.tx_errors += 1
            self.bus_down = True
            self.last_error = " ".join(str(exc).split())
            return False
        self.tx_frames += 1
        if self.tap is not None:
            self.tap(message, False)
        return True

    def recv(self, timeout: float) -> can.Message | None:
        """Receive one data frame or None; error frames are counted and skipped.

        An error frame is not what the caller waits for, so after one the read goes on at once
        (without blocking) for a frame queued behind it: returning None instead would look like
        an empty queue to a caller whose deadline has passed, and cost it that cycle's feedback.
        """
        while True:
            try:
                message = self.bus.recv(timeout)
            except (can.CanError, OSError) as exc:
                self.bus_down = True
                self.last_error = " ".join(str(exc).split())
                return None
            if message is None:
                return None
            if self.tap is not None:
                self.tap(message, True)
            if not message.is_error_frame:
                self.rx_frames += 1
                return message
            self.error_frames += 1
            timeout = 0.0

    def close(self) -> None:
        with contextlib.suppress(can.CanError, OSError):
            self.bus.shutdown()
