"""CRC-8/SAE-J1850, the checksum that ends every frame of the contract.

Parameters (the Rocksoft model): width 8, poly 0x1D, init 0xFF, refin false, refout false,
xorout 0xFF, check 0x4B (the CRC of the ASCII bytes "123456789"). It is the CRC of AUTOSAR's E2E
profile 1, which conditioner firmware usually has in its vendor library already.

Written here rather than taken from a package because the per-cycle path needs a table lookup with
the frame identifier folded in once at load time (`seed_for_id`); the generic CRC packages on PyPI
either run a bit loop per byte in Python or allocate per call.
"""

from __future__ import annotations

POLY = 0x1D
INIT = 0xFF
XOROUT = 0xFF
CHECK = 0x4B


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


TABLE = _make_table()


def update(state: int, data: bytes | bytearray | memoryview) -> int:
    """Feed `data` into a running (not yet xor-ed out) CRC state."""
    table = TABLE
    for byte in data:
        state = table[state ^ byte]
    return state


def crc8(data: bytes | bytearray | memoryview) -> int:
    """The CRC-8/SAE-J1850 of `data` alone."""
    return update(INIT, data) ^ XOROUT


def seed_for_id(arbitration_id: int) -> int:
    """The running state after the identifier's two big-endian bytes.

    The contract folds the 11-bit identifier into each frame's CRC, so that a frame whose
    identifier was corrupted, or a valid payload sent under the wrong identifier, fails the check.
    """
    return update(INIT, arbitration_id.to_bytes(2, "big"))


def frame_crc(arbitration_id: int, body: bytes | bytearray | memoryview) -> int:
    """The CRC byte of a frame: identifier then every data byte before the CRC byte."""
    return update(seed_for_id(arbitration_id), body) ^ XOROUT


def _make_pair_table() -> tuple[int, ...]:
    """Two bytes per lookup: index = little-endian 16-bit word of the next two bytes ^ state.

    For bytes b0, b1 (b0 first on the wire) the word is b0 | b1 << 8, so the state xors into the
    low byte, exactly where TABLE wants it: PAIR_TABLE[w ^ c] == TABLE[TABLE[b0 ^ c] ^ b1].
    """
    return tuple(TABLE[TABLE[w & 0xFF] ^ (w >> 8)] for w in range(1 << 16))


PAIR_TABLE = _make_pair_table()
