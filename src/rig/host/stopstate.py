"""What the bus said last: the COMMAND last sent and the conditioner's state after the safe stop.

The summary must report what happened, not what the driver's attributes last held: the driver
keeps the state of the last STATUS (sent every 100 ms, so usually from before the stop) and
ignores the FEEDBACK answering the safe stop's SYNCs. The frame ring holds every frame the host
sent and received, so the truth is read back from it once the run is over: the last COMMAND
that left (voltage, enable, counter as encoded on the bus) and the last report of the
conditioner (STATUS or FEEDBACK) that came after the safe stop began.
"""

from __future__ import annotations

from typing import Any

from rig.host.client import state_name
from rig.protocol import DecodeError, Protocol
from rig.record import CondState, Ring

# Frames read back from the end of the ring: a run's last cycles and the safe stop's frames.
LOOKBACK = 256


def frames_since(frames: Ring, mark: int, lookback: int = LOOKBACK):
    """The frame records from `lookback` before index `mark` to the newest one (still held)."""
    reader = frames.reader("newest")
    reader.next_index = max(0, mark - lookback, frames.write_seq - frames.capacity + 1)
    records, _ = reader.read_new()
    first = reader.next_index - len(records)
    return records, first


def last_frames(frames: Ring, mark: int, protocol: Protocol) -> dict[str, Any]:
    """`last_command` and the conditioner's state after the stop (frames from index `mark`).

    Returns {"last_command": {...} | None, "state": name | None, "state_from": text,
    "enabled": bool | None}; state is None when nothing came from the conditioner after `mark`.
    """
    records, first = frames_since(frames, mark)
    command = protocol.command
    result: dict[str, Any] = {"last_command": None, "state": None,
                              "state_from": "nothing received after the safe stop began",
                              "enabled": None}
    for i in range(len(records) - 1, -1, -1):
        rec = records[i]
        fid = int(rec["arbitration_id"])
        data = bytes(rec["data"][: int(rec["dlc"])])
        if result["last_command"] is None and not rec["is_rx"] and fid == command.frame_id:
            result["last_command"] = _decoded_command(protocol, data)
        if result["state"] is None and rec["is_rx"] and first + i >= mark:
            _state_from(protocol, fid, data, result)
        if result["last_command"] is not None and result["state"] is not None:
            break
    return result


def _decoded_command(protocol: Protocol, data: bytes) -> dict[str, Any]:
    try:
        values = protocol.command.decode_dict(data)
    except (DecodeError, KeyError) as exc:  # a frame we sent that does not decode: say so
        return {"undecodable": f"{type(exc).__name__}: {exc}", "data": data.hex()}
    return {"voltage_V": values["ValveVoltage"], "enable": bool(values["Enable"]),
            "fault_clear": bool(values["FaultClear"]), "counter": int(values["Counter"])}


def _state_from(protocol: Protocol, fid: int, data: bytes, result: dict[str, Any]) -> None:
    """Fill result's state from a STATUS or FEEDBACK frame (others, or undecodable: skipped)."""
    try:
        if fid == protocol.status.frame_id:
            state = int(protocol.status.decode_dict(data)["State"])
            result["state"] = state_name(state)
            result["state_from"] = "STATUS after the safe stop"
        elif fid == protocol.feedback.frame_id:
            values = protocol.feedback.decode_dict(data)
            enabled = bool(values["Enabled"])
            result["enabled"] = enabled
            result["state"] = (CondState.FAULT if values["Fault"] else
                               CondState.ENABLED if enabled else CondState.DISABLED).name
            result["state_from"] = "FEEDBACK after the safe stop"
    except (DecodeError, KeyError):
        return  # a corrupt frame (counted by the driver already) says nothing; look further
