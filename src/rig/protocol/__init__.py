"""The frame contract (dbc/conditioner.dbc) and its compiled codecs.

The names below are loaded on first use (PEP 562): `rig.protocol.errors` is the root of rig's
errors (rig.errors re-exports RigError), and every `rig` command imports it at start; it must
not pay for cantools, which only the commands that load a DBC need.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "COUNTER_MODULO": "codec",
    "CounterCheck": "codec",
    "MessageCodec": "codec",
    "Protocol": "codec",
    "counter_jump": "codec",
    "load_protocol": "codec",
    "REQUIRED": "contract",
    "default_dbc_path": "contract",
    "load_database": "contract",
    "crc8": "crc",
    "frame_crc": "crc",
    "CounterError": "errors",
    "CrcError": "errors",
    "DbcError": "errors",
    "DecodeError": "errors",
    "DlcError": "errors",
    "EncodeRangeError": "errors",
    "ProtocolError": "errors",
    "UnknownIdError": "errors",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rig.protocol' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"rig.protocol.{module}"), name)
    globals()[name] = value
    return value
