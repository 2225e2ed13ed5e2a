"""The live dashboard process: reads the cycle ring and the control block, renders with rich.

It runs in its own process (never in the cycle's), reads at ``refresh_hz`` and beats the
dashboard heartbeat in the control block each refresh. Keys are read from the terminal in
cbreak mode (no Enter needed, Ctrl-C still a signal) with ``select`` as the pause between
refreshes, so waiting for a key never holds up the render; with no terminal on stdin keys are
simply not read. 's'/'q' and Ctrl-C only *request* the safe stop: the dashboard keeps showing
the run until the host reports DONE (a second Ctrl-C leaves at once).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import select
import sys
import termios
import time
import tty
from collections.abc import Iterator

from rich.console import Console
from rich.live import Live

from rig.dashboard.render import render
from rig.dashboard.state import DashboardState
from rig.record.layout import CYCLE_DTYPE
from rig.record.ring import Ring
from rig.record.runcontrol import RunControl, RunState, StopSource

STOP_KEYS = frozenset("sSqQ")


@contextlib.contextmanager
def _cbreak(fd: int | None) -> Iterator[int | None]:
    """Put the terminal on ``fd`` in cbreak mode for the duration; None when not a tty."""
    if fd is None or not os.isatty(fd):
        yield None
        return
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield fd
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _wait_for_keys(fd: int | None, timeout: float) -> str:
    """Wait up to ``timeout`` for key presses; returns what was typed (maybe nothing)."""
    if fd is None:
        time.sleep(timeout)
        return ""
    ready, _, _ = select.select([fd], [], [], timeout)
    return os.read(fd, 64).decode(errors="replace") if ready else ""


def run_dashboard(
    cycle_ring_name: str,
    control_name: str,
    refresh_hz: float = 4,
    *,
    console: Console | None = None,
    key_fd: int | None = 0,
) -> DashboardState:
    """Show the run until the host reports DONE (or disappears); returns the final state.

    ``key_fd``: the terminal to read keys from (stdin by default; None to not read keys).
    """
    control = RunControl.attach(control_name)
    ring = Ring.attach(cycle_ring_name, CYCLE_DTYPE)
    reader = ring.reader("oldest")
    state = DashboardState()
    period = 1.0 / refresh_hz
    interrupts = 0
    try:
        with (
            _cbreak(key_fd) as fd,
            Live(
                render(state),
                console=console,
                auto_refresh=False,
                redirect_stdout=False,
                redirect_stderr=False,
            ) as live,
        ):
            while True:
                try:
                    records, lost = reader.read_new()
                    state.update(records, lost)
                    run_state = control.state
                    host_lost = run_state != RunState.DONE and not control.host_alive()
                    state.set_control(
                        run_state=run_state.name,
                        meta=control.meta,
                        stop_requested=control.stop_requested,
                        host_lost=host_lost,
                    )
                    control.beat_dashboard()
                    live.update(render(state), refresh=True)
                    if run_state == RunState.DONE or host_lost:
                        break
                    if STOP_KEYS.intersection(_wait_for_keys(fd, period)):
                        control.request_stop(StopSource.DASHBOARD_KEY)
                except KeyboardInterrupt:
                    control.request_stop(StopSource.DASHBOARD_INTERRUPT)
                    interrupts += 1
                    if interrupts >= 2:
                        break
    finally:
        ring.close()
        control.close()
    return state


def start_dashboard(
    cycle_ring_name: str, control_name: str, refresh_hz: float = 4
) -> multiprocessing.Process:
    """Start the dashboard in a new 'spawn' process on this terminal and return it."""
    ctx = multiprocessing.get_context("spawn")
    proc = ctx.Process(
        target=run_dashboard,
        args=(cycle_ring_name, control_name, refresh_hz),
        name="rig-dashboard",
    )
    proc.start()
    return proc


def main(argv: list[str] | None = None) -> int:
    """``python -m rig.dashboard CYCLE_RING CONTROL [REFRESH_HZ]``."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) not in (2, 3):
        print("usage: python -m rig.dashboard CYCLE_RING CONTROL [REFRESH_HZ]", file=sys.stderr)
        return 2
    run_dashboard(args[0], args[1], float(args[2]) if len(args) == 3 else 4)
    return 0
