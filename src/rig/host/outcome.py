"""How a run ended, as types: the kind of stop and its words, and the run's outcome.

The words are for the operator (the summary, the dashboard, the CLI's last line); the kind is
for the code that decides on them (the exit status, rig compare's "stopped by a signal", the
safe stop's naming of a latched fault). Deciding on the words, as the code once did with
`reason == "stop requested"`, breaks the day the words are improved.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class StopKind(enum.Enum):
    """Why the cycles ended before their duration."""

    INTERLOCK = "interlock"  # a host interlock with action "stop" (rig.host.safety)
    CONDITIONER = "conditioner"  # the conditioner: fault latched, e-stop, heartbeat, contract
    REQUEST = "request"  # the operator: the dashboard's key, `rig stop`, the control block
    SIGNAL = "signal"  # SIGINT / SIGTERM to the host
    OVERRUN = "overrun"  # the deadline-miss policy or storm limit (rig.host.scheduler)
    BUS = "bus"  # the bus went down (rig.host.bus.Link)
    PREROLL = "preroll"  # the pre-roll did not see a usable conditioner
    EXCEPTION = "exception"  # an exception in the cycle (its traceback is kept)


@dataclass(frozen=True)
class StopReason:
    kind: StopKind
    text: str
    signum: int | None = None  # the signal's number, for a SIGNAL stop

    def __str__(self) -> str:
        return self.text


@dataclass(frozen=True)
class RunOutcome:
    """The run's end: completed (reason None) or stopped, and why."""

    reason: StopReason | None = None

    @property
    def completed(self) -> bool:
        return self.reason is None

    @property
    def exit(self) -> str:
        """The summary's `exit`: "completed" or "stopped: <reason>"."""
        return "completed" if self.reason is None else f"stopped: {self.reason.text}"
