"""`rig goto` / `rig center`: the move profile, the move on the emulator, refusals, the e-stop.

Moves run in lockstep on the in-process emulator (deterministic, faster than real time) with the
recorder on, so the assertions are on the recorded trajectory.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.bench.motion import (
    SPEED_MARGIN,
    TOLERANCE,
    MoveRangeError,
    SmoothMove,
    center,
    goto,
)
from rig.trajectory import Reference
from test_bench_support import Tap, rig_toml, run_cli, sim_rig


@pytest.mark.parametrize(("x0", "x1", "speed", "accel"), [
    (0.0, 0.05, 0.02, 0.2),  # cruises at the speed limit
    (0.01, -0.002, 0.05, 0.2),  # too short to cruise: the ramps meet below the limit
    (-0.03, 0.09, 0.1, 1.0),
])
def test_move_profile_respects_its_limits_and_is_rest_to_rest(x0, x1, speed, accel):
    move = SmoothMove(x0, x1, speed, accel, dwell_s=0.1)
    assert isinstance(move, Reference)
    t = np.linspace(-0.1, move.duration_s + 0.1, 20001)
    xd, v, a, j = np.array([move.sample(float(ti)) for ti in t]).T
    assert np.max(np.abs(v)) <= speed * (1 + 1e-9)
    assert np.max(np.abs(a)) <= accel * (1 + 1e-6)
    assert xd[0] == x0 and xd[-1] == pytest.approx(x1, abs=1e-12)
    assert np.all(np.diff(xd) * np.sign(x1 - x0) >= -1e-15)  # monotonic: no overshoot
    for k in (0, -1):
        assert v[k] == a[k] == j[k] == 0.0
    assert np.all(xd[t <= 0.1] == x0)  # the dwell holds the start
    dt = t[1] - t[0]
    # the derivatives are those of the position (a C2 profile with continuous jerk)
    assert np.max(np.abs(np.gradient(xd, dt) - v)) < 1e-6 * speed / dt
    assert np.max(np.abs(np.gradient(v, dt) - a)) < 2e-3 * accel
    assert np.max(np.abs(np.diff(j))) < 0.01 * np.max(np.abs(j))


def test_goto_reaches_the_target_within_its_speed_limit(channel, tmp_path):
    rig = sim_rig(channel)
    speed, target = 0.04, 0.03
    result = goto(rig, target, speed=speed, accel=0.4, hold_s=0.4, lockstep=True,
                  out_dir=tmp_path / "goto")
    assert result.exit == "completed" and result.stop_reason is None
    assert result.reached
    assert abs(result.error_m) <= TOLERANCE
    assert result.overshoot_m < 0.2e-3
    # The reference cruises below the limit; the piston (20-cycle differences of the recorded
    # position) stays under it too, stick-slip at the start included.
    assert result.peak_reference_speed_m_s <= SPEED_MARGIN * speed * 1.01
    assert result.peak_speed_m_s <= speed
    cycles = np.load(tmp_path / "goto" / "cycles.npy")
    assert cycles["y"][-1] == pytest.approx(target, abs=TOLERANCE)
    assert (tmp_path / "goto" / "summary.json").exists()


def test_center_goes_to_the_middle_of_the_soft_limits(channel, tmp_path):
    rig = sim_rig(channel, emulator={"y0": 0.02},
                  limits={"position_min_m": -0.1, "position_max_m": 0.06})
    result = center(rig, speed=0.05, accel=0.5, release=True, lockstep=True,
                    out_dir=tmp_path / "center")
    assert result.target_m == pytest.approx(-0.02)
    assert result.start_m == pytest.approx(0.02, abs=1e-4)
    assert result.reached


@pytest.mark.parametrize("target", [0.121, -0.5, math.nan])
def test_targets_outside_the_soft_limits_are_refused_before_anything_is_sent(channel, target):
    with Tap(channel) as tap:
        with pytest.raises(MoveRangeError, match="outside the soft limits"):
            goto(sim_rig(channel), target, lockstep=True)
        assert tap.collect() == []


def test_cli_refusal_is_one_line_and_exit_2(channel, tmp_path, capsys):
    path = rig_toml(tmp_path / "rig.toml", channel)
    assert run_cli(["goto", "130", "--rig", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "outside the soft limits" in err and "120" in err


def test_conditioner_estop_during_a_move_ends_in_the_safe_stop_and_names_it(channel, tmp_path):
    # Emulator time starts at the run's first SYNC: 0.3 s pre-roll, then the move.
    rig = sim_rig(channel, emulator={"faults": [{"kind": "estop", "at_s": 0.8}]})
    with Tap(channel) as tap:
        result = goto(rig, 0.05, speed=0.04, lockstep=True, out_dir=tmp_path / "estop")
        commands = tap.decoded("COMMAND")
        feedback = tap.decoded("FEEDBACK")
    assert result.exit.startswith("stopped")
    assert "e-stop" in result.stop_reason
    assert not result.reached and 0.0 < result.final_m < 0.04  # stopped on the way
    assert any(f["EStop"] == 1 for f in feedback)
    enabled = [i for i, c in enumerate(commands) if c["Enable"] == 1]
    assert enabled, "the move was enabled before the e-stop"
    # Everything after the e-stop's cycle is the safe stop: 0 V, disabled, to the last frame.
    tail = commands[enabled[-1] + 1:]
    assert len(tail) >= 3
    assert all(c["Enable"] == 0 and c["ValveVoltage"] == 0.0 for c in tail)


def test_cli_goto_prints_the_move_and_exits_0(channel, tmp_path, capsys):
    path = rig_toml(tmp_path / "rig.toml", channel)
    code = run_cli(["goto", "-10", "--rig", str(path), "--lockstep", "--speed", "40",
                    "--hold", "0.3", "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "-10.000 mm" in out and "completed" in out


def test_cli_center_titles_its_own_table(channel, tmp_path, capsys):
    path = rig_toml(tmp_path / "rig.toml", channel)
    code = run_cli(["center", "--rig", str(path), "--lockstep", "--hold", "0.2",
                    "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "rig center" in out and "rig goto" not in out


@pytest.mark.parametrize(("peak", "said"), [(0.0108, "exceeded the speed limit by 8 %"),
                                            (0.0095, None), (None, None)])
def test_a_move_says_by_how_much_it_exceeded_its_speed_limit(capsys, peak, said):
    from rig.bench import _print_move
    from rig.bench.motion import MoveResult

    result = MoveResult(0.0, 0.05, 0.010, 0.2, 5.0, "completed", None, "run",
                        final_m=0.05, peak_speed_m_s=peak)
    _print_move(result, "rig goto")
    out = capsys.readouterr().out
    if said is None:
        assert "exceeded" not in out
        assert result.speed_excess in (None, 0.0)
    else:
        assert said in out and "10.8 against 10.0 mm/s" in out
        assert result.speed_excess == pytest.approx(0.08)
