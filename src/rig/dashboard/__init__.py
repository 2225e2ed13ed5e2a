"""The terminal dashboard: ``render(DashboardState)`` (pure) and the live process around it."""

from rig.dashboard.live import run_dashboard, start_dashboard
from rig.dashboard.render import render, sparkline, voltage_bar
from rig.dashboard.state import DashboardState

__all__ = [
    "DashboardState",
    "render",
    "run_dashboard",
    "sparkline",
    "start_dashboard",
    "voltage_bar",
]
