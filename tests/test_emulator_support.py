"""A minimal host for the emulator tests: real python-can `virtual` buses, the real codec.

The test is the host: it sends SYNC / COMMAND / CONFIG_REQ frames encoded with rig.protocol
and decodes what the emulator sends back, exactly as the driver will, but without importing
the driver (so these tests say something about the contract, not about the driver).
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from typing import Any

import can

from rig.emulator import Emulator, EmulatorConfig
from rig.protocol import DecodeError, load_protocol

PROTOCOL = load_protocol()
_channels = itertools.count()


@dataclass
class Frame:
    """A frame the host received: name (or hex id), decoded values or the decode error."""

    name: str
    values: dict[str, Any] | None
    error: str | None
    data: bytes


class Host:
    """The test's end of the bus; `emu` is a lockstep Emulator unless mode= says otherwise."""

    def __init__(self, **config: Any) -> None:
        self.p = PROTOCOL
        channel = f"emu-test-{os.getpid()}-{next(_channels)}"
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.emu_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        config.setdefault("mode", "lockstep")
        clock = config.pop("clock", None)
        kwargs = {"clock": clock} if clock is not None else {}
        self.emu = Emulator(self.emu_bus, EmulatorConfig(**config), protocol=self.p, **kwargs)
        self.k = 0
        self.config_counter = 0

    def close(self) -> None:
        self.emu.stop()
        self.bus.shutdown()
        self.emu_bus.shutdown()

    def send_raw(self, arbitration_id: int, data: bytes, **kwargs: Any) -> list[Frame]:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                  is_extended_id=kwargs.pop("is_extended_id", False), **kwargs))
        self.emu.serve_pending()
        return self.frames()

    def frames(self) -> list[Frame]:
        out = []
        msg = self.bus.recv(0.0)
        while msg is not None:
            data = bytes(msg.data)
            try:
                codec = self.p.codec_for(msg.arbitration_id)
                out.append(Frame(codec.name, codec.decode_dict(data), None, data))
            except DecodeError as exc:
                name = self.p.by_id.get(msg.arbitration_id)
                out.append(Frame(name.name if name else hex(msg.arbitration_id), None,
                                 type(exc).__name__, data))
            msg = self.bus.recv(0.0)
        return out

    def sync(self, counter: int | None = None) -> list[Frame]:
        """Send SYNC (cycle counter by default) and return what came back."""
        c = self.k % 16 if counter is None else counter
        self.k += 1
        return self.send_raw(self.p.sync.frame_id, self.p.sync.encode(c))

    def command(self, voltage: float = 0.0, enable: int = 0, clear: int = 0,
                counter: int | None = None) -> list[Frame]:
        """Send COMMAND for the current cycle (the last SYNC's counter by default)."""
        c = (self.k - 1) % 16 if counter is None else counter
        return self.send_raw(self.p.command.frame_id,
                             self.p.command.encode(voltage, enable, clear, c))

    def cycle(self, voltage: float = 0.0, enable: int = 0, clear: int = 0) -> dict | None:
        """SYNC, then COMMAND; returns the cycle's FEEDBACK values (None if none came)."""
        fb = feedbacks(self.sync())
        self.command(voltage, enable, clear)
        return fb[-1] if fb else None

    def config(self, op: str, param: str, value: int = 0) -> dict:
        """CONFIG_REQ -> the one CONFIG_REPLY's values (with names for Status and Param)."""
        req = self.p.config_req
        ops = {n: c for c, n in req.signals["Op"].choices.items()}
        params = {n: c for c, n in req.signals["Param"].choices.items()}
        data = req.encode(ops[op], params[param], value, self.config_counter)
        replies = [f for f in self.send_raw(req.frame_id, data) if f.name == "CONFIG_REPLY"]
        assert len(replies) == 1
        reply = dict(replies[0].values)
        assert reply["Counter"] == self.config_counter
        self.config_counter = (self.config_counter + 1) % 16
        reply["status"] = self.p.config_reply.choice("Status", reply["Status"])
        return reply


def feedbacks(frames: list[Frame]) -> list[dict]:
    return [f.values for f in frames if f.name == "FEEDBACK" and f.values is not None]


def named(frames: list[Frame], name: str) -> list[dict]:
    return [f.values for f in frames if f.name == name and f.values is not None]


class ManualClock:
    """A clock the test moves by hand, for the real-time mode without wall-clock asserts."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t
