"""CRC-8/SAE-J1850 with the identifier folded in: the check value, and what it must detect."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.protocol import CrcError, crc8, frame_crc, load_protocol
from rig.protocol import crc as crc_module

PROTOCOL = load_protocol()
CODECS = list(PROTOCOL.codecs.values())
IDS = [c.name for c in CODECS]


def _bitwise_crc8(data: bytes) -> int:
    """The textbook bit-at-a-time definition, independent of the module's lookup tables."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_check_value() -> None:
    assert crc8(b"123456789") == 0x4B == crc_module.CHECK


def test_empty_input_is_init_xor_xorout() -> None:
    assert crc8(b"") == 0x00


@settings(max_examples=200)
@given(st.binary(max_size=16))
def test_table_crc_matches_bitwise_definition(data: bytes) -> None:
    assert crc8(data) == _bitwise_crc8(data)


@settings(max_examples=200)
@given(st.integers(0, 0x7FF), st.binary(max_size=7))
def test_frame_crc_is_crc_over_big_endian_id_then_body(arbitration_id: int, body: bytes) -> None:
    expected = _bitwise_crc8(arbitration_id.to_bytes(2, "big") + body)
    assert frame_crc(arbitration_id, body) == expected


def test_pair_table_equals_two_single_lookups() -> None:
    table, pair = crc_module.TABLE, crc_module.PAIR_TABLE
    for state in (0x00, 0x5A, 0xFF):
        for word in range(0, 1 << 16, 257):
            b0, b1 = word & 0xFF, word >> 8
            assert pair[word ^ state] == table[table[b0 ^ state] ^ b1]


def _sample_frame(codec) -> bytes:
    """A frame with every signal at a non-zero in-range value, so every byte carries data."""
    values = []
    for name in codec.signal_names:
        spec = codec.signals[name]
        values.append(spec.maximum if spec.scale == 1 else (spec.minimum + spec.maximum) / 3)
    return codec.encode(*values)


@pytest.mark.parametrize("codec", CODECS, ids=IDS)
def test_every_single_bit_flip_is_detected(codec) -> None:
    frame = _sample_frame(codec)
    codec.decode(frame)  # the untouched frame is accepted
    for bit in range(8 * len(frame)):
        corrupted = bytearray(frame)
        corrupted[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(CrcError, match=codec.name):
            codec.decode(bytes(corrupted))


@pytest.mark.parametrize("codec", CODECS, ids=IDS)
def test_identifier_single_bit_flips_change_the_crc(codec) -> None:
    body = _sample_frame(codec)[:-1]
    good = frame_crc(codec.frame_id, body)
    for bit in range(11):
        assert frame_crc(codec.frame_id ^ (1 << bit), body) != good


@pytest.mark.parametrize("codec", CODECS, ids=IDS)
@settings(max_examples=25)
@given(payload=st.data())
def test_payload_under_another_contract_id_fails(codec, payload) -> None:
    """The CRC is affine, so a difference of identifiers is caught whatever the payload."""
    body = payload.draw(st.binary(min_size=codec.length - 1, max_size=codec.length - 1))
    frame = body + bytes([frame_crc(codec.frame_id, body)])
    codec.decode(frame)
    for other in CODECS:
        if other is codec:
            continue
        assert frame_crc(other.frame_id, body) != frame[-1]
        if other.length == codec.length:
            with pytest.raises(CrcError, match=other.name):
                other.decode(frame)
