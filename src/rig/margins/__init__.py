"""`rig margins`: gain and delay margins of a loop, measured through the stack and linearised.

The measured figures come from bisection over short lockstep runs of the full stack
(`rig.margins.measure`, probes in `rig.margins.probe`), the limit cycle detected by the
oscillation interlock's detector; the linear ones from the loop linearised at mid-stroke
(`rig.margins.linear`, python-control). Both are printed side by side: the first is what the
nonlinear stack does (saturation, boundary layers, friction, quantisation), the second what
small-signal theory predicts, and a large gap between them is itself a finding.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

from rig.errors import RigError

MARGINS_EXTRA = "needs python-control for the margins: pip install -e '.[margins]'"
# Said under the table when the two halves disagree the other way round from usual (the
# stack bounded, the small-signal loop unstable): rig.margins.linear.small_signal_stable.
BOUNDED_BY_THE_STACK = (
    "The linearised loop is unstable where the probes, which watch the piston, see no limit "
    "cycle: something nonlinear bounds it (a sliding-mode law's boundary layer, the plant's "
    "friction), so the valve command can run a limit cycle the piston hardly follows; "
    "rig tune does not keep such a set.")


def require_control(command: str = "rig margins") -> None:
    """One line naming the command and the extra when python-control is missing."""
    try:
        import control  # noqa: F401
    except ImportError:
        raise RigError(f"{command} {MARGINS_EXTRA}") from None


def dead_time_s(rig) -> float:
    """Sample-to-actuation dead time of the emulated loop: the emulator's in-cycle dead time
    (lockstep) plus the plant's transport delay."""
    from rig.emulator import emulator_config_from_table
    from rig.margins.probe import emulator_plant

    table = {**rig.emulator, "mode": "lockstep"}
    table.setdefault("period_s", rig.cycle.period_s)
    config = emulator_config_from_table(table, str(rig.source or "<rig>"))
    return config.dead_time_s + emulator_plant(rig).delay_s


def loop_margins(rig, controller: str, gain_set: str, gains: dict | None = None,
                 steps: int | None = None, observer_hz: float = 40.0,
                 stable_at: tuple[float, float] = (0.0, 0.0)) -> dict[str, Any]:
    """Measured and linear margins of one loop, as the JSON-ready dict every report uses
    (`stable_at`: a gain [dB] and delay [s] known stable, rig.margins.measure.measure)."""
    from rig.margins.linear import linear_margins
    from rig.margins.measure import STEPS, limit_cycle_detector, measure, stable_without_friction
    from rig.margins.probe import Loop, emulator_plant
    from rig.plant import load_plant

    plant = emulator_plant(rig)
    loop = Loop(rig, plant, controller, gain_set, gains, observer_hz)
    detector = limit_cycle_detector(rig)
    measured = measure(loop, detector, steps or STEPS, stable_at=stable_at)
    linear = linear_margins(plant, load_plant(rig.model_plant), controller, gain_set,
                            dead_time_s(rig), rig.cycle.period_s, observer_hz, gains)
    lin = {k: (v if not isinstance(v, float) or math.isfinite(v) else None)
           for k, v in asdict(linear).items()}
    lin["delay_ms"] = None if lin.pop("delay_s") is None else linear.delay_s * 1e3
    return {"controller": controller, "gain_set": gain_set, "plant": plant.name,
            "measured": {**measured.as_dict(),
                         "stable_without_friction": stable_without_friction(
                             loop, detector, not measured.gain.unstable_at_zero)},
            "linear": {k: _plain(v) for k, v in lin.items()}}


def _plain(value: Any) -> Any:
    return float(value) if hasattr(value, "dtype") else value


def margin_cells(doc: dict[str, Any]) -> tuple[str, str, str, str]:
    """(gain measured, gain linear, delay measured, delay linear) as table text."""
    meas, lin = doc["measured"], doc["linear"]

    def cell(m: dict, unit: str) -> str:
        if m["unstable_as_is"]:
            return "unstable"
        return (f"{m['value']:.1f} {unit}" if m["bounded"] else f"> {m['lo']:.1f} {unit}")

    def lcell(value: float | None, unit: str) -> str:
        if not lin["closed_loop_stable"]:
            return "unstable"
        return "∞" if value is None else f"{value:.1f} {unit}"

    return (cell(meas["gain_db"], "dB"), lcell(lin["gain_db"], "dB"),
            cell(meas["delay_ms"], "ms"), lcell(lin["delay_ms"], "ms"))


def _cmd_margins(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from rig.config import load_rig
    from rig.control.gains import ControlConfigError, resolve_gains
    from rig.margins.probe import emulator_plant

    require_control()
    rig = load_rig(args.rig)
    emulator_plant(rig)  # an emulated rig, or one line saying so
    try:
        resolve_gains(args.controller, args.gains)
    except ControlConfigError as exc:
        raise RigError(f"--gains: {exc}") from None
    doc = loop_margins(rig, args.controller, args.gains, steps=args.steps)
    g_meas, g_lin, d_meas, d_lin = margin_cells(doc)
    lin = doc["linear"]
    table = Table(title=f"rig margins: {args.controller.upper()}, gains {args.gains}, "
                        f"plant {doc['plant']}")
    for column in ("margin", "measured (stack) [stable, unstable]", "linear (mid-stroke)"):
        table.add_column(column)
    meas = doc["measured"]
    table.add_row("gain", f"{g_meas} {_bracket(meas['gain_db'])}", g_lin)
    table.add_row("delay (extra dead time)", f"{d_meas} {_bracket(meas['delay_ms'])}", d_lin)
    table.add_row("as it is, no Coulomb friction",
                  "stable" if meas["stable_without_friction"] else "unstable: needs the friction",
                  "(has no friction)")
    table.add_row("phase", "–", "∞" if lin["phase_deg"] is None
                  else f"{lin['phase_deg']:.1f}°")
    table.add_row("crossover", "–", "–" if lin["crossover_hz"] is None
                  else f"{lin['crossover_hz']:.1f} Hz")
    Console().print(table)
    if not lin["closed_loop_stable"] and not meas["gain_db"]["unstable_as_is"]:
        Console().print(BOUNDED_BY_THE_STACK, highlight=False)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


def _bracket(m: dict) -> str:
    """[largest stable, smallest unstable] probed."""
    return f"[{m['lo']:.2f}, {m['hi']:.2f}]" if m["bounded"] else f"[{m['lo']:.2f}, –]"


def _steps(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 1 <= value <= 12:
        raise argparse.ArgumentTypeError(f"{text!r} must be 1..12")
    return value


def add_subparser(subparsers) -> None:
    """Add `rig margins` to the `rig` command's subparsers."""
    p = subparsers.add_parser("margins", help="gain and delay margins: measured through the "
                                              "stack and from the linearised loop")
    p.add_argument("--rig", help="an emulated rig profile (default: the embedded simulated rig)")
    p.add_argument("--controller", choices=("absmc", "smc", "pid"), default="absmc")
    p.add_argument("--gains", default="bench",
                   help="shipped gain-set name or a gains TOML path (default: bench)")
    p.add_argument("--steps", type=_steps, default=None,
                   help="bisection steps per margin (default 6: 0.5 dB, 0.3 ms)")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.set_defaults(func=_cmd_margins)
