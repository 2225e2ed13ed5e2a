"""rig: a hydraulic servo-actuator test-bench driver over CAN, with a plant emulator."""

__version__ = "0.1.0"
