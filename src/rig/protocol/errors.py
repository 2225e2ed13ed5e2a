"""Typed protocol errors.

Every failure the cycle can meet on the wire has its own type so the driver can count it by kind
(a CRC storm and a wrong DLC point at different faults on a bench) without parsing messages, and
every message is one line naming the frame and, where there is one, the signal.
"""

from __future__ import annotations


class RigError(Exception):
    """An error an operator can act on; its message is one line naming the file, key or frame.

    The root of every error the CLI turns into that line and exit 2. It lives here, at the
    bottom of the package, because rig.protocol imports nothing of rig above it: rig.errors
    re-exports it, and a bad DBC (DbcError) is one of them without rig.protocol knowing the CLI.
    """


class ProtocolError(Exception):
    """Base of every error raised by rig.protocol."""


class DbcError(ProtocolError, RigError):
    """The DBC file is unreadable or does not define exactly the contract the codec compiles.

    The message is one line: `<file>: <reason>` for the file as a whole, `<file>: <MESSAGE>:
    <reason>` or `<file>: <MESSAGE>.<Signal>: <reason>` for one item.
    """

    def __init__(self, path: object, reason: str, item: str | None = None) -> None:
        self.path = path
        self.item = item
        self.reason = reason
        where = f"{path}: {item}" if item else f"{path}"
        super().__init__(f"{where}: {reason}")


class EncodeRangeError(ProtocolError):
    """A physical value lies outside its signal's DBC range (saturate before encoding)."""

    def __init__(self, message: str, signal: str, value: float, minimum: float, maximum: float):
        self.message_name = message
        self.signal = signal
        self.value = value
        super().__init__(
            f"{message}.{signal}: value {value!r} outside the DBC range [{minimum}, {maximum}]"
        )


class DecodeError(ProtocolError):
    """A received frame cannot be trusted; subclasses say why."""


class UnknownIdError(DecodeError):
    """The identifier is not in the contract."""

    def __init__(self, arbitration_id: int):
        self.arbitration_id = arbitration_id
        super().__init__(f"frame 0x{arbitration_id:03X}: identifier not in the DBC")


class DlcError(DecodeError):
    """The frame has a data length other than the DBC's."""

    def __init__(self, message: str, got: int, expected: int):
        self.message_name = message
        super().__init__(f"{message}: DLC {got}, the DBC says {expected}")


class CrcError(DecodeError):
    """The frame's CRC byte does not match its identifier and data."""

    def __init__(self, message: str, got: int, expected: int):
        self.message_name = message
        super().__init__(f"{message}: CRC 0x{got:02X}, expected 0x{expected:02X}")


class CounterError(DecodeError):
    """A rolling counter skipped or repeated; `jump` is how far it moved (mod 16)."""

    def __init__(self, message: str, got: int, expected: int, jump: int):
        self.message_name = message
        self.got = got
        self.expected = expected
        self.jump = jump
        super().__init__(f"{message}: counter {got}, expected {expected} (jump {jump})")
