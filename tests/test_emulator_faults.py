"""Every fault injection, shown by its effect on the frames the host receives."""

from __future__ import annotations

import math

import pytest

from rig.emulator import EmulatorConfigError, fault_event
from rig.plant import load_plant
from test_emulator_support import PROTOCOL, ManualClock, feedbacks, named

P = PROTOCOL
POS = P.feedback.signals["Position"]
T = 0.001


def _counters(frames):
    return [f["Counter"] for f in feedbacks(frames)]


def test_drop_feedback_by_count_and_by_duration(make_host):
    host = make_host()
    for _ in range(3):
        host.cycle()
    host.emu.inject("drop_feedback", count=3)
    got = []
    for _ in range(8):
        got += _counters(host.sync())
    assert got == [6, 7, 8, 9, 10]  # cycles 3, 4, 5 dropped
    assert host.emu.feedbacks_dropped == 3 and "drop_feedback" not in host.emu.active_faults
    host.emu.inject("drop_feedback", duration_s=0.005)
    got = []
    for _ in range(8):
        got += _counters(host.sync())
    assert len(got) == 4  # the samples at +1 .. +4 ms fell within the 5 ms


def test_delay_feedback_in_lockstep_arrives_after_the_command(make_host):
    host = make_host()
    host.cycle()
    host.emu.inject("delay_feedback", count=2)
    assert feedbacks(host.sync()) == []
    after_command = host.command()
    assert _counters(after_command) == [1]
    assert feedbacks(host.sync()) == []  # the second delayed one
    assert _counters(host.sync()) == [2, 3]  # no command came: sent before the next one


def test_delay_feedback_in_real_time_waits_the_delay(make_host):
    clock = ManualClock()
    host = make_host(mode="realtime", clock=clock)
    host.emu.inject("delay_feedback", delay_s=0.002)
    assert feedbacks(host.sync()) == []
    clock.t += 0.001
    host.emu.serve_pending()
    assert feedbacks(host.frames()) == []
    clock.t += 0.0011
    host.emu.serve_pending()
    assert _counters(host.frames()) == [0]


def test_corrupt_crc_on_feedback_and_status(make_host):
    host = make_host()
    host.emu.inject("corrupt_crc", count=2)
    frames = host.sync() + host.sync() + host.sync()
    fb = [f for f in frames if f.name == "FEEDBACK"]
    assert [f.error for f in fb] == ["CrcError", "CrcError", None]
    host.emu.inject("corrupt_crc", frames=["STATUS"], duration_s=0.5)
    frames = []
    for _ in range(250):
        frames += host.sync()
    status = [f for f in frames if f.name == "STATUS"]
    assert status and all(f.error == "CrcError" for f in status)
    assert all(f.error is None for f in frames if f.name in ("FEEDBACK", "AUX"))


def test_freeze_sensor_holds_one_channel_while_the_plant_moves(make_host):
    host = make_host(plant="paper")
    for _ in range(5):
        host.cycle(5.0, enable=1)
    host.emu.inject("freeze_sensor", sensor="position", duration_s=0.030)
    seen = [host.cycle(5.0, enable=1) for _ in range(25)]
    assert len({f["Position"] for f in seen}) == 1
    assert len({f["PressureA"] for f in seen}) > 5
    assert abs(host.emu.plant.y - seen[0]["Position"]) > 100 * POS.scale
    later = [host.cycle(5.0, enable=1)["Position"] for _ in range(10)]
    assert len(set(later)) > 5  # the duration ended: the sensor follows again


def test_sensor_out_of_range_reads_the_rail_and_latches(make_host):
    host = make_host()
    host.cycle(0.0, enable=1)
    host.emu.inject("sensor_out_of_range", sensor="pressure_b")
    fb = host.cycle(0.0, enable=1)
    assert fb["PressureB"] == P.feedback.signals["PressureB"].maximum
    assert fb["Fault"] == 1 and host.emu.fault_name == "SENSOR_RANGE"
    host.emu.inject("sensor_out_of_range", sensor="position", value=-0.2)
    assert host.cycle()["Position"] == POS.minimum


@pytest.mark.parametrize("profile", ["constant", "step", "sine", "combined"])
def test_load_force_profiles_reach_aux_and_the_plant(make_host, profile):
    host = make_host(plant="paper", position_noise_m=0.0)
    params = {
        "constant": {"force_N": 2000.0},
        "step": {"force_N": 2000.0, "step_s": 0.05},
        "sine": {"amplitude_N": 1000.0, "frequency_hz": 5.0, "offset_N": 500.0},
        "combined": {"amplitude_N": 1000.0, "frequency_hz": 5.0, "offset_N": 500.0,
                     "force_N": 2000.0, "step_s": 0.05},
    }[profile]
    host.emu.inject("load_force", profile=profile, **params)
    frames = []
    for _ in range(200):
        frames += host.sync()
        frames += host.command(0.0, enable=1)
    forces = [a["LoadForce"] for a in named(frames, "AUX")]
    times = [0.01 * k for k in range(len(forces))]  # every 10 ms from t = 0
    if profile == "constant":
        assert set(forces) == {2000.0}
    elif profile == "step":
        assert forces[:5] == [0.0] * 5 and set(forces[5:]) == {2000.0}
    else:
        for t, f in zip(times, forces, strict=True):
            expected = 500.0 + 1000.0 * math.sin(2 * math.pi * 5.0 * t)
            if profile == "combined" and t >= 0.05 - 1e-9:
                expected += 2000.0
            assert f == pytest.approx(expected, abs=1000.0 * 2 * math.pi * 5 * T)
    assert host.emu.plant.y < -POS.scale * 3  # a force opposing extension pushes the rod in


def test_silent_stops_every_frame_for_its_duration(make_host):
    host = make_host()
    host.emu.inject("silent", duration_s=0.020)
    quiet = []
    for _ in range(19):
        quiet += host.sync() + host.command()
    quiet += host.sync()
    assert quiet == [] and host.emu.syncs == 20 and host.emu.suppressed_frames > 20
    assert named(host.command(), "AUX")  # at 20 ms, the end of the cycle: talking again
    assert _counters(host.sync()) == [4]  # cycle 20: the cycles were still counted


def test_supply_loss_shows_in_aux_and_latches_supply_low_while_enabled(make_host):
    host = make_host(plant="bench")
    host.cycle(0.0, enable=1)
    host.emu.inject("supply_loss", pressure_Pa=2.0e6, duration_s=0.05)
    frames = []
    for _ in range(20):
        frames += host.sync() + host.command(0.0, enable=1)
    assert named(frames, "AUX")[-1]["SupplyPressure"] == 2.0e6
    assert host.emu.fault_name == "SUPPLY_LOW"
    fb = feedbacks(frames)[-1]
    assert fb["PressureA"] + fb["PressureB"] == pytest.approx(2.0e6, abs=2000)
    for _ in range(40):
        frames += host.sync()
    assert named(frames, "AUX")[-1]["SupplyPressure"] == load_plant("bench").Ps


def test_estop_sets_the_bit_drives_zero_and_latches_until_closed_and_cleared(make_host):
    host = make_host()
    host.cycle(3.0, enable=1)
    host.emu.inject("estop", duration_s=0.005)
    assert host.emu.valve_voltage == 0.0
    fb = host.cycle(0.0, enable=0, clear=1)
    assert fb["EStop"] == 1 and fb["Fault"] == 1
    assert host.emu.fault_name == "ESTOP"  # cleared while open: re-latched at once
    for _ in range(6):
        fb = host.cycle(0.0, enable=0)
    assert fb["EStop"] == 0 and fb["Fault"] == 1  # closed again, still latched
    host.cycle(0.0, enable=0, clear=1)
    assert host.emu.fault_name == "NONE"


def test_wrong_protocol_version_and_no_heartbeat(make_host):
    host = make_host()
    host.emu.inject("wrong_protocol_version")
    frames = host.sync()
    assert named(frames, "STATUS")[0]["ProtocolVersion"] == P.version + 1
    host.emu.inject("wrong_protocol_version", version=42)
    host.emu.inject("no_heartbeat", duration_s=0.25)
    frames = []
    for _ in range(300):
        frames += host.sync()
    status, aux = named(frames, "STATUS"), named(frames, "AUX")
    assert len(aux) == 30 and len(status) == 1  # only the one at 0.3 s, after the outage
    assert status[0]["ProtocolVersion"] == 42


def test_duplicate_and_reorder_feedback(make_host):
    host = make_host()
    host.emu.inject("duplicate_feedback", count=2)
    got = []
    for _ in range(3):
        got += _counters(host.sync())
    assert got == [0, 0, 1, 1, 2]
    host.emu.inject("reorder_feedback", count=2)
    got = []
    for _ in range(5):
        got += _counters(host.sync())
    assert got == [4, 3, 6, 5, 7]


def test_disable_watchdog_suppresses_the_trip_for_its_duration(make_host):
    host = make_host(watchdog_s=0.005)
    host.cycle(1.0, enable=1)
    host.emu.inject("disable_watchdog", duration_s=0.030)
    for _ in range(25):
        host.sync()
    assert host.emu.state_name == "ENABLED" and host.emu.watchdog_trips == 0
    for _ in range(10):
        host.sync()
    assert host.emu.fault_name == "WATCHDOG"
    assert host.emu.fault_history[0][0] == pytest.approx(0.031, abs=1e-9)  # at its end


def test_slow_feedback_samples_late(make_host):
    host = make_host(plant="paper", position_noise_m=0.0, pressure_noise_Pa=0.0)
    for _ in range(20):
        host.cycle(10.0, enable=1)
    t_sync = host.emu.time
    host.emu.inject("slow_feedback", latency_s=0.0004, count=1)
    fb = feedbacks(host.sync())[0]
    assert host.emu.time == pytest.approx(t_sync + 0.0004, abs=1e-12)
    assert fb["Position"] == pytest.approx(
        POS.minimum + round((host.emu.plant.y - POS.minimum) / POS.scale) * POS.scale, abs=1e-12)
    host.command(10.0, enable=1)
    assert host.emu.time == pytest.approx(t_sync + T, abs=1e-12)  # the cycle keeps its length


def test_scheduled_faults_start_at_their_time(make_host):
    events = (fault_event({"kind": "drop_feedback", "at_s": 0.010, "count": 2}, "test"),)
    host = make_host(faults=events)
    got = []
    for _ in range(15):
        got += _counters(host.sync())
    assert got == [k % 16 for k in range(15) if k not in (10, 11)]


def test_inject_refuses_unknown_kinds_and_parameters(make_host):
    host = make_host()
    with pytest.raises(EmulatorConfigError, match="unknown fault 'explode'"):
        host.emu.inject("explode")
    with pytest.raises(EmulatorConfigError, match="drop_feedback: colour: unknown parameter"):
        host.emu.inject("drop_feedback", colour=1)
    with pytest.raises(EmulatorConfigError, match="sensor: 'thermometer' is not one of"):
        host.emu.inject("freeze_sensor", sensor="thermometer")

