"""The compiled codecs against the DBC and against cantools, for every frame the DBC defines.

The frame list comes from iterating the DBC, so a frame added to the contract is covered here
without touching this file.
"""

from __future__ import annotations

import math

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.protocol import (
    DlcError,
    EncodeRangeError,
    UnknownIdError,
    default_dbc_path,
    frame_crc,
    load_protocol,
)

DB = cantools.database.load_file(str(default_dbc_path()), database_format="dbc", strict=True)
PROTOCOL = load_protocol()
MESSAGES = list(DB.messages)
NAMES = [m.name for m in MESSAGES]


def _fields(message) -> list:
    """The message's signals other than the CRC, in the codec's argument order."""
    codec = PROTOCOL[message.name]
    return [message.get_signal_by_name(name) for name in codec.signal_names]


def _is_plain(signal) -> bool:
    return signal.scale == 1 and signal.offset == 0


def _signal_values(signal) -> st.SearchStrategy:
    """In-range physical values: the extremes, zero when it is in range, negatives when signed."""
    lo, hi = signal.minimum, signal.maximum
    if _is_plain(signal):
        return st.one_of(st.sampled_from([int(lo), int(hi)]), st.integers(int(lo), int(hi)))
    edges = [float(lo), float(hi)] + ([0.0] if lo < 0 < hi else [])
    parts = [st.sampled_from(edges), st.floats(float(lo), float(hi))]
    if lo < 0:
        parts.append(st.floats(float(lo), -abs(signal.scale) / 3))
    return st.one_of(parts)


def _message_values(data, message) -> list:
    return [data.draw(_signal_values(s), label=s.name) for s in _fields(message)]


def _cantools_frame(message, values: list) -> bytes:
    """cantools' own encoding, with the CRC byte that frame_crc gives over its body."""
    named = {s.name: v for s, v in zip(_fields(message), values, strict=True)}
    body = message.encode({**named, "CRC": 0})[:-1]
    return message.encode({**named, "CRC": frame_crc(message.frame_id, body)})


def test_every_dbc_message_has_a_codec() -> None:
    assert sorted(PROTOCOL.codecs) == sorted(NAMES)
    for message in MESSAGES:
        codec = PROTOCOL.codec_for(message.frame_id)
        assert codec.name == message.name
        assert codec.length == message.length
        assert set(codec.signal_names) == {s.name for s in message.signals} - {"CRC"}


@pytest.mark.parametrize("message", MESSAGES, ids=NAMES)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_round_trip_within_half_a_scale_step(message, data) -> None:
    codec = PROTOCOL[message.name]
    values = _message_values(data, message)
    decoded = codec.decode(codec.encode(*values))
    for signal, sent, got in zip(_fields(message), values, decoded, strict=True):
        if _is_plain(signal):
            assert got == sent, signal.name
            assert isinstance(got, int), signal.name
        else:
            tolerance = abs(signal.scale) / 2 * (1 + 1e-9) + 1e-12 * abs(sent)
            assert abs(got - sent) <= tolerance, (signal.name, sent, got)


@pytest.mark.parametrize("message", MESSAGES, ids=NAMES)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_encode_equals_cantools_byte_for_byte(message, data) -> None:
    values = _message_values(data, message)
    assert PROTOCOL[message.name].encode(*values) == _cantools_frame(message, values)


@pytest.mark.parametrize("message", MESSAGES, ids=NAMES)
def test_encode_equals_cantools_at_every_corner(message) -> None:
    """All signals at their minimum, then all at their maximum: every bit position set."""
    fields = _fields(message)
    codec = PROTOCOL[message.name]
    for corner in ([s.minimum for s in fields], [s.maximum for s in fields]):
        assert codec.encode(*corner) == _cantools_frame(message, corner)


@pytest.mark.parametrize("message", MESSAGES, ids=NAMES)
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_decode_equals_cantools_on_raw_payloads(message, data) -> None:
    """Any body bits at all (reserved bits and out-of-range codes included), with a valid CRC."""
    body = data.draw(st.binary(min_size=message.length - 1, max_size=message.length - 1))
    frame = body + bytes([frame_crc(message.frame_id, body)])
    codec = PROTOCOL[message.name]
    expected = message.decode(frame, decode_choices=False)
    assert codec.decode_dict(frame) == {k: v for k, v in expected.items() if k != "CRC"}
    assert expected["CRC"] == frame[-1]


@pytest.mark.parametrize("message", MESSAGES, ids=NAMES)
def test_decode_equals_cantools_on_all_ones_and_zeros(message) -> None:
    for fill in (0x00, 0xFF):
        body = bytes([fill] * (message.length - 1))
        frame = body + bytes([frame_crc(message.frame_id, body)])
        expected = message.decode(frame, decode_choices=False)
        expected.pop("CRC")
        assert PROTOCOL[message.name].decode_dict(frame) == expected


@pytest.mark.parametrize("message", MESSAGES, ids=NAMES)
def test_decode_accepts_bytearray_and_memoryview(message) -> None:
    codec = PROTOCOL[message.name]
    frame = codec.encode(*[s.maximum for s in _fields(message)])
    assert codec.decode(bytearray(frame)) == codec.decode(memoryview(frame)) == codec.decode(frame)


def test_valve_voltage_limits_are_exactly_24_volts() -> None:
    command = PROTOCOL.command
    for volts in (24.0, -24.0):
        assert command.decode(command.encode(volts, 1, 0, 0))[0] == volts
    for volts in (24.0001, -24.0001, math.inf, -math.inf):
        with pytest.raises(EncodeRangeError, match=r"COMMAND\.ValveVoltage"):
            command.encode(volts, 1, 0, 0)


def test_nan_is_refused() -> None:
    with pytest.raises(EncodeRangeError, match=r"COMMAND\.ValveVoltage") as caught:
        PROTOCOL.command.encode(math.nan, 0, 0, 0)
    assert caught.value.message_name == "COMMAND"
    assert caught.value.signal == "ValveVoltage"
    assert math.isnan(caught.value.value)


@pytest.mark.parametrize("message", MESSAGES, ids=NAMES)
def test_every_signal_refuses_values_just_outside_its_range(message) -> None:
    codec = PROTOCOL[message.name]
    fields = _fields(message)
    lows = [s.minimum for s in fields]
    for i, signal in enumerate(fields):
        step = abs(signal.scale) / 100
        for bad in (signal.minimum - step, signal.maximum + step, math.nan):
            values = list(lows)
            values[i] = bad
            with pytest.raises(EncodeRangeError) as caught:
                codec.encode(*values)
            text = str(caught.value)
            assert f"{message.name}.{signal.name}" in text
            assert "\n" not in text


def test_encode_dict_names_an_unknown_signal() -> None:
    with pytest.raises(KeyError, match="COMMAND: no signal Voltage"):
        PROTOCOL.command.encode_dict({"Voltage": 1.0})
    frame = PROTOCOL.command.encode_dict({"ValveVoltage": -3.0, "Counter": 7})
    assert PROTOCOL.command.decode_dict(frame) == {
        "ValveVoltage": -3.0, "Enable": 0, "FaultClear": 0, "Counter": 7,
    }


@pytest.mark.parametrize("message", MESSAGES, ids=NAMES)
def test_wrong_dlc_names_the_message(message) -> None:
    codec = PROTOCOL[message.name]
    frame = codec.encode(*[s.minimum for s in _fields(message)])
    for bad in (frame[:-1], frame + b"\x00", b""):
        with pytest.raises(DlcError, match=rf"^{message.name}: DLC {len(bad)}, ") as caught:
            codec.decode(bad)
        assert caught.value.message_name == message.name


@pytest.mark.parametrize("arbitration_id", [0x000, 0x013, 0x7FF, 0x1FFFFFFF])
def test_unknown_id_is_reported_in_hex(arbitration_id: int) -> None:
    with pytest.raises(UnknownIdError, match=f"0x{arbitration_id:03X}") as caught:
        PROTOCOL.codec_for(arbitration_id)
    assert caught.value.arbitration_id == arbitration_id
    with pytest.raises(UnknownIdError):
        PROTOCOL.decode_any(arbitration_id, bytes(8))


def test_decode_any_dispatches_on_the_identifier() -> None:
    frame = PROTOCOL.command.encode(1.5, 1, 0, 3)
    assert PROTOCOL.decode_any(PROTOCOL.command.frame_id, frame) == (
        "COMMAND", {"ValveVoltage": 1.5, "Enable": 1, "FaultClear": 0, "Counter": 3},
    )


def test_choice_names_enumerated_values() -> None:
    assert PROTOCOL.status.choice("State", 3) == "FAULT"
    assert PROTOCOL.status.choice("FaultCode", 1) == "WATCHDOG"
    assert PROTOCOL.config_reply.choice("Status", 4) == "NOT_WHILE_ENABLED"
    assert PROTOCOL.status.choice("State", 9) == "9"
