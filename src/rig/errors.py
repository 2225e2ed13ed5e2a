"""The project's error base: anything the CLI turns into one line and a non-zero exit."""

from __future__ import annotations

# Defined in rig.protocol (which imports nothing of rig above it), so that a bad DBC is a
# RigError too; every other module takes it from here.
from rig.protocol.errors import RigError

__all__ = ["BusError", "ConfigError", "RigError"]


class ConfigError(RigError):
    """A TOML file (rig profile, experiment, calibration) is missing, malformed or invalid."""


class BusError(RigError):
    """The CAN bus cannot be opened or has failed."""


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived while no run was there to stop safely: the command ends.

    A KeyboardInterrupt, so that code cleaning up on Ctrl-C cleans up on SIGTERM the same way.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum
