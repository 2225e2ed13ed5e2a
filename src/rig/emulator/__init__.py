"""The CAN plant emulator: the signal conditioner and the hydraulic actuator as one CAN node.

It meets the host only in the frame contract (rig.protocol) and simulates only the plant
(rig.plant); it never imports the host's driver, scheduler, controllers, bus or CLI, exactly as
the real conditioner knows nothing of the host but the DBC (tests/test_emulator_boundary.py).
"""

from rig.emulator.cli import main
from rig.emulator.conditioner import Emulator
from rig.emulator.config import MODES, EmulatorConfig, emulator_config_from_table
from rig.emulator.faults import KINDS, EmulatorConfigError, FaultEvent, fault_event

__all__ = [
    "KINDS",
    "MODES",
    "Emulator",
    "EmulatorConfig",
    "EmulatorConfigError",
    "FaultEvent",
    "emulator_config_from_table",
    "fault_event",
    "main",
]
