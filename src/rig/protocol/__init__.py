"""The frame contract (dbc/conditioner.dbc) and its compiled codecs."""

from rig.protocol.codec import (
    COUNTER_MODULO,
    CounterCheck,
    MessageCodec,
    Protocol,
    counter_jump,
    load_protocol,
)
from rig.protocol.contract import REQUIRED, default_dbc_path, load_database
from rig.protocol.crc import crc8, frame_crc
from rig.protocol.errors import (
    CounterError,
    CrcError,
    DbcError,
    DecodeError,
    DlcError,
    EncodeRangeError,
    ProtocolError,
    UnknownIdError,
)

__all__ = [
    "COUNTER_MODULO",
    "REQUIRED",
    "CounterCheck",
    "CounterError",
    "CrcError",
    "DbcError",
    "DecodeError",
    "DlcError",
    "EncodeRangeError",
    "MessageCodec",
    "Protocol",
    "ProtocolError",
    "UnknownIdError",
    "counter_jump",
    "crc8",
    "default_dbc_path",
    "frame_crc",
    "load_database",
    "load_protocol",
]
