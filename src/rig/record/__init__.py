"""Recording: the cycle's records in shared memory, and the processes that read them.

``layout``   the cycle and CAN-frame record dtypes (one source of truth, struct derived)
``ring``     single-producer multi-reader shared-memory ring (seqlock style, no lock)
``control``  the run's control block: stop request, run state, heartbeats, metadata
``recorder`` the recorder process: cycles.npy, frames.log (.blf), recording.json
``replay``   play a recorded frames.log back onto a python-can bus
"""

from rig.record.layout import CYCLE_DTYPE, FRAME_DTYPE, CondState, CycleFlag
from rig.record.ring import Ring, RingReader
from rig.record.runcontrol import RecorderStatus, RunControl, RunState, StopSource

__all__ = [
    "CYCLE_DTYPE",
    "FRAME_DTYPE",
    "CondState",
    "CycleFlag",
    "RecorderStatus",
    "Ring",
    "RingReader",
    "RunControl",
    "RunState",
    "StopSource",
]
