"""The python-can Message the host and the emulator send: the same type, with a cheap copy.

python-can's virtual bus delivers a frame by `copy.deepcopy(message)` for each receiver, and
Message.__deepcopy__ rebuilds it through Message(**12 fields) and deep-copies its channel and
data on the way: ~1.6 µs of the ~3.8 µs a send costs here, twice in every host cycle. A frame
is a flat record of immutable values (our payloads are `bytes`), so copying its slots is a
complete deep copy; it costs ~0.5 µs. On SocketCAN nothing is copied and this is a Message.
"""

from __future__ import annotations

import can

_new = object.__new__


class Frame(can.Message):
    """A can.Message whose deep copy is a copy of its slots (a bytearray payload is copied)."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict | None) -> Frame:
        new = _new(Frame)
        new.timestamp = self.timestamp
        new.arbitration_id = self.arbitration_id
        new.is_extended_id = self.is_extended_id
        new.is_remote_frame = self.is_remote_frame
        new.is_error_frame = self.is_error_frame
        new.channel = self.channel
        new.dlc = self.dlc
        data = self.data
        new.data = data if type(data) is bytes else bytearray(data)
        new.is_fd = self.is_fd
        new.is_rx = self.is_rx
        new.bitrate_switch = self.bitrate_switch
        new.error_state_indicator = self.error_state_indicator
        return new
