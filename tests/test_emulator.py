"""The emulated conditioner over a real python-can virtual bus: the test is the host."""

from __future__ import annotations

import itertools
import math
import random

import can
import pytest

from rig.emulator import Emulator, EmulatorConfig
from rig.plant import Plant, load_plant
from rig.protocol import frame_crc
from test_emulator_support import PROTOCOL, Host, ManualClock, feedbacks, named

P = PROTOCOL
POS = P.feedback.signals["Position"]
PA = P.feedback.signals["PressureA"]
T = 0.001
DEAD = 0.0003


def _q(x: float, spec) -> float:
    """The A/D reading of x: nearest code on the DBC grid, clamped to the range."""
    code = min(max(round((x - spec.minimum) / spec.scale), 0),
               round((spec.maximum - spec.minimum) / spec.scale))
    return spec.minimum + code * spec.scale


def test_feedback_echoes_the_sync_counter_through_the_wrap(make_host):
    host = make_host()
    got = []
    for k in range(40):
        counter = (k * 7 + 3) % 16 if k >= 20 else k % 16
        got += [f["Counter"] for f in feedbacks(host.sync(counter))]
    assert got == [k % 16 for k in range(20)] + [(k * 7 + 3) % 16 for k in range(20, 40)]
    assert host.emu.counter_errors == 20  # the second half jumps by 7 each time


def test_feedback_samples_the_plant_before_the_cycles_command(make_host):
    """Feedback k = plant at k*T; command k acts from k*T + dead time (reference plant)."""
    host = make_host(plant="bench", position_noise_m=0.0, pressure_noise_Pa=0.0)
    ref = Plant(load_plant("bench"))
    u_prev = 0.0
    for k in range(60):
        u = P.command.decode(P.command.encode(3.0 * math.sin(0.2 * k), 1, 0, 0))[0]  # the D/A
        fb = host.cycle(u, enable=1)
        assert host.emu.time == pytest.approx((k + 1) * T, abs=1e-12)
        assert fb["Position"] == pytest.approx(_q(ref.y, POS), abs=1e-12)
        assert fb["PressureA"] == _q(ref.pA, PA)
        ref.advance(u_prev, DEAD)
        ref.advance(u, T - DEAD)
        u_prev = u
    assert abs(ref.y) > 50 * POS.scale  # the plant moved: the comparison is not trivial


def test_feedback_k_does_not_depend_on_command_k(make_host):
    a = make_host(position_noise_m=0.0, pressure_noise_Pa=0.0)
    b = make_host(position_noise_m=0.0, pressure_noise_Pa=0.0)
    for _ in range(20):
        assert a.cycle(2.0, 1) == b.cycle(2.0, 1)
    fa, fb = a.cycle(2.0, 1), b.cycle(-10.0, 1)  # only the command of this cycle differs
    assert fa == fb
    assert a.cycle(2.0, 1)["PressureA"] != b.cycle(2.0, 1)["PressureA"]


def test_watchdog_trips_within_one_period_of_its_timeout_and_latches(make_host):
    host = make_host(watchdog_s=0.020)
    for _ in range(10):
        host.cycle(1.0, enable=1)
    last_command = host.emu.machine.last_cmd_time
    assert host.emu.state_name == "ENABLED"
    trip_time = None
    for _ in range(40):
        fb = feedbacks(host.sync())[0]
        if fb["Fault"]:
            trip_time = host.emu.time  # the sample instant of this SYNC
            break
    assert trip_time is not None
    assert 0.020 <= trip_time - last_command <= 0.020 + T + 1e-9
    assert fb["WatchdogTripped"] == 1 and fb["Enabled"] == 0
    assert host.emu.fault_history[0][0] == pytest.approx(last_command + 0.020, abs=1e-9)
    assert host.emu.valve_voltage == 0.0 and host.emu.watchdog_trips == 1
    for _ in range(5):  # latched: enabling commands are ignored
        fb = host.cycle(5.0, enable=1)
    assert fb["Fault"] == 1 and host.emu.valve_voltage == 0.0
    frames = []
    for _ in range(120):
        frames += host.sync()
    status = named(frames, "STATUS")[-1]
    assert P.status.choice("FaultCode", status["FaultCode"]) == "WATCHDOG"
    assert status["WatchdogTrips"] == 1 and P.status.choice("State", status["State"]) == "FAULT"


def test_watchdog_in_real_time_counts_elapsed_time(make_host):
    clock = ManualClock()
    host = make_host(mode="realtime", clock=clock, watchdog_s=0.020)
    clock.t += 0.001
    host.sync()
    host.command(1.0, enable=1)
    t_cmd = host.emu.time
    clock.t += 0.019
    host.emu.serve_pending()
    assert host.emu.state_name == "ENABLED"
    clock.t += 0.003  # nothing received: the loop's timeout tick brings the plant to now
    host.emu.serve_pending()
    assert host.emu.fault_name == "WATCHDOG"
    assert host.emu.fault_history[0][0] == pytest.approx(t_cmd + 0.020, abs=1e-9)


def test_real_time_sync_samples_the_last_whole_step_and_a_command_acts_at_its_arrival(make_host):
    clock = ManualClock()
    host = make_host(mode="realtime", clock=clock)
    dt = host.emu.plant.dt
    clock.t += 10.5 * dt
    host.sync()
    assert host.emu.time == pytest.approx(10 * dt, abs=1e-12)  # half a step behind the clock
    clock.t += 0.2 * dt
    host.command(1.0, enable=1)
    assert host.emu.time == pytest.approx(10.7 * dt, abs=1e-12)  # never ahead of the clock


def test_integrating_ahead_to_the_next_tick_changes_nothing_the_host_sees(make_host):
    # The embedded rig integrates the plant up to the next tick in the host's idle time; the
    # FEEDBACK at that tick must be the one a plant integrated at the SYNC would give.
    clock_a, clock_b = ManualClock(), ManualClock()
    ahead = make_host(mode="realtime", clock=clock_a)
    at_sync = make_host(mode="realtime", clock=clock_b)
    t0 = clock_a.t
    positions = []
    for k in range(1, 30):
        tick = t0 + k * T
        for clock in (clock_a, clock_b):
            clock.t = tick + 3e-6  # each SYNC a few µs after its tick
        fb_a, fb_b = feedbacks(ahead.sync()), feedbacks(at_sync.sync())
        assert fb_a == fb_b and fb_a
        positions.append(fb_a[0]["Position"])
        for clock in (clock_a, clock_b):
            clock.t = tick + 0.0002
        ahead.command(3.0 * math.sin(k / 5), enable=1)
        at_sync.command(3.0 * math.sin(k / 5), enable=1)
        ahead.emu.integrate_until(tick + T)
        assert ahead.emu.time == pytest.approx(k * T + T, abs=1e-9)
    assert max(positions) - min(positions) > 10 * POS.scale  # the piston moved meanwhile


def test_integrate_until_leaves_a_lockstep_emulator_alone(make_host):
    host = make_host()
    host.cycle(1.0, enable=1)
    before = host.emu.time
    host.emu.integrate_until(before + 1.0)
    assert host.emu.time == before


def test_a_conditioner_never_commanded_or_disabled_sits_disabled_without_fault(make_host):
    host = make_host(watchdog_s=0.005)
    for _ in range(50):
        fb = feedbacks(host.sync())[0]
    assert host.emu.state_name == "DISABLED" and fb["Fault"] == 0
    for _ in range(5):
        host.cycle(1.0, enable=1)
    host.cycle(0.0, enable=0)
    for _ in range(50):  # the host disabled and went away: nothing to protect
        host.sync()
    assert host.emu.state_name == "DISABLED" and host.emu.watchdog_trips == 0


def test_disabled_outputs_zero_volts_and_the_plant_does_not_move(make_host):
    host = make_host(plant="paper", position_noise_m=0.0, pressure_noise_Pa=0.0)
    positions = set()
    for _ in range(100):
        fb = host.cycle(20.0, enable=0)
        positions.add(fb["Position"])
        assert host.emu.valve_voltage == 0.0 and fb["Enabled"] == 0
    assert host.emu.plant.y == 0.0 and positions == {_q(0.0, POS)}
    fb = host.cycle(20.0, enable=1)
    assert host.emu.valve_voltage == pytest.approx(20.0, abs=0.00075 / 2)  # the D/A's code
    for _ in range(5):
        fb = host.cycle(20.0, enable=1)
    assert fb["Position"] > _q(0.0, POS) + 10 * POS.scale


def test_fault_clear_is_honoured_only_at_zero_volts_and_disabled(make_host):
    host = make_host(watchdog_s=0.005)
    host.cycle(1.0, enable=1)
    for _ in range(10):
        host.sync()
    assert host.emu.fault_name == "WATCHDOG"
    host.cycle(0.5, enable=0, clear=1)
    assert host.emu.fault_name == "WATCHDOG"
    host.cycle(0.0, enable=1, clear=1)
    assert host.emu.fault_name == "WATCHDOG" and host.emu.clear_refused == 2
    fb = host.cycle(0.0, enable=0, clear=1)
    assert fb["Fault"] == 1  # sampled before the clear arrived
    assert host.emu.state_name == "DISABLED" and host.emu.fault_name == "NONE"
    fb = host.cycle(2.0, enable=1)
    assert fb["Fault"] == 0 and fb["WatchdogTripped"] == 0
    assert host.emu.state_name == "ENABLED"
    assert host.emu.valve_voltage == pytest.approx(2.0, abs=0.00075 / 2)


def test_quantisation_steps_equal_the_dbc_scale(make_host):
    host = make_host(plant="paper", position_noise_m=0.0, pressure_noise_Pa=0.0)
    seen = []
    for _ in range(200):
        fb = host.cycle(0.3, enable=1)
        seen.append((fb["Position"], fb["PressureA"], fb["PressureB"]))
    for (y, pa, pb) in seen:
        assert (y - POS.minimum) / POS.scale == pytest.approx(round((y - POS.minimum) / POS.scale),
                                                             abs=1e-6)
        assert pa / PA.scale == round(pa / PA.scale) and pb / PA.scale == round(pb / PA.scale)
    steps = {round((b[0] - a[0]) / POS.scale) for a, b in itertools.pairwise(seen)}
    assert 1 in steps  # slow motion: single-code steps are seen, nothing finer exists
    smallest = min(abs(b[0] - a[0]) for a, b in itertools.pairwise(seen) if b[0] != a[0])
    assert smallest == pytest.approx(POS.scale, rel=1e-6)


def test_sensor_noise_is_gaussian_with_the_configured_std(make_host):
    host = make_host(plant="paper", position_noise_m=2 * POS.scale, seed=3)
    codes = [round((feedbacks(host.sync())[0]["Position"] - POS.minimum) / POS.scale)
             for _ in range(2000)]
    mean = sum(codes) / len(codes)
    std = math.sqrt(sum((c - mean) ** 2 for c in codes) / len(codes))
    assert mean == pytest.approx(32768, abs=0.3)
    assert 1.8 < std < 2.3  # 2 codes of noise plus the rounding's 1/sqrt(12)


def _run(seed: int, n: int = 300) -> list[bytes]:
    host = Host(plant="bench", seed=seed)
    try:
        out = []
        for k in range(n):
            out += [f.data for f in host.sync()]
            out += [f.data for f in host.command(4.0 * math.sin(0.05 * k), enable=1)]
        return out
    finally:
        host.close()


def test_lockstep_runs_are_bit_identical_for_a_seed_and_differ_for_another():
    a, b, c = _run(7), _run(7), _run(8)
    assert len(a) > 300 and a == b
    assert a != c


def test_slow_frames_have_their_periods_and_own_counters(make_host):
    host = make_host()
    frames = []
    for _ in range(250):
        frames += host.sync()
        frames += host.command(0.0, 0)
    aux, status, diag = named(frames, "AUX"), named(frames, "STATUS"), named(frames, "DIAG")
    assert len(aux) == 26 and len(status) == 3 and len(diag) == 3  # t = 0 .. 0.25 s
    assert [a["Counter"] for a in aux] == [k % 16 for k in range(26)]
    assert [s["Counter"] for s in status] == [0, 1, 2]
    assert aux[0]["SupplyPressure"] == load_plant("bench").Ps and aux[0]["OilTemperature"] == 40
    assert all(s["ProtocolVersion"] == P.version for s in status)
    assert (status[0]["FirmwareMajor"], status[0]["FirmwareMinor"]) == (1, 0)
    assert [s["Uptime"] for s in status] == [0, 0, 0]


def test_crc_errors_are_counted_and_latch_a_fault_at_the_limit(make_host):
    host = make_host(error_limit=5)
    host.cycle(1.0, enable=1)
    for k in range(4):
        host.sync()
        data = bytearray(P.command.encode(1.0, 1, 0, (host.k - 1) % 16))
        data[-1] ^= 0x5A
        host.send_raw(P.command.frame_id, bytes(data))
        assert host.emu.crc_errors == k + 1
        host.command(1.0, enable=1)
    assert host.emu.state_name == "ENABLED"
    host.send_raw(P.sync.frame_id, b"\x00")  # wrong DLC counts as a CRC error too
    assert host.emu.fault_name == "CRC_ERRORS" and host.emu.valve_voltage == 0.0
    frames = []
    for _ in range(100):
        frames += host.sync()
    assert named(frames, "DIAG")[-1]["CrcErrors"] == 5


def test_late_commands_and_counter_errors(make_host):
    host = make_host(error_limit=3)
    host.cycle(1.0, enable=1)
    host.sync()
    host.sync()
    host.command(-1.0, enable=1, counter=(host.k - 2) % 16)  # the previous cycle's, now late
    assert host.emu.late_commands == 1
    assert host.emu.counter_errors == 0  # the COMMAND stream itself is in sequence
    assert host.emu.valve_voltage == pytest.approx(-1.0, abs=0.00075)  # still applied
    for _ in range(2):  # a jump, then a repeat, of the COMMAND stream's counter
        host.sync()
        host.command(1.0, enable=1, counter=7)
    assert host.emu.counter_errors == 2 and host.emu.state_name == "ENABLED"
    host.sync(counter=(host.k + 3) % 16)
    assert host.emu.counter_errors == 3 and host.emu.fault_name == "COUNTER_ERRORS"


def test_config_round_trip_changes_the_watchdog(make_host):
    host = make_host()
    assert host.config("READ", "WATCHDOG_TIMEOUT_US")["Value"] == 20000
    reply = host.config("WRITE", "WATCHDOG_TIMEOUT_US", 50000)
    assert reply["status"] == "OK" and reply["Value"] == 50000
    assert host.config("READ", "WATCHDOG_TIMEOUT_US")["Value"] == 50000
    host.cycle(1.0, enable=1)
    t_cmd = host.emu.machine.last_cmd_time
    refused = host.config("WRITE", "WATCHDOG_TIMEOUT_US", 30000)
    assert refused["status"] == "NOT_WHILE_ENABLED" and refused["Value"] == 50000
    while not host.emu.watchdog_trips:
        host.sync()
    assert host.emu.fault_history[0][0] - t_cmd == pytest.approx(0.050, abs=1e-9)


def test_config_refusals(make_host):
    host = make_host()
    assert host.config("READ", "PROTOCOL_VERSION")["Value"] == P.version
    assert host.config("READ", "FIRMWARE_VERSION")["Value"] == 256
    assert host.config("WRITE", "PROTOCOL_VERSION", 9)["status"] == "READ_ONLY"
    assert host.config("READ", "NONE")["status"] == "UNKNOWN_PARAM"
    out = host.config("WRITE", "POSITION_MAX_UM", 200000)
    assert out["status"] == "OUT_OF_RANGE" and out["Value"] == 130000
    out = host.config("WRITE", "POSITION_MAX_UM", -131000)
    assert out["status"] == "BAD_REQUEST" and out["Value"] == 130000
    assert host.config("WRITE", "WATCHDOG_TIMEOUT_US", 0)["status"] == "OUT_OF_RANGE"
    assert host.config("WRITE", "ERROR_LIMIT", 3)["Value"] == 3
    data = P.config_req.encode(0, 0, 0, host.config_counter)
    raw = bytearray(data)
    raw[1] = 200  # a Param beyond the table: answered with NONE
    raw[-1] = frame_crc(P.config_req.frame_id, bytes(raw[:-1]))
    reply = next(f for f in host.send_raw(P.config_req.frame_id, bytes(raw))
             if f.name == "CONFIG_REPLY").values
    assert P.config_reply.choice("Status", reply["Status"]) == "UNKNOWN_PARAM"


def test_plausibility_limits_from_config_latch_sensor_range_and_supply_low(make_host):
    host = make_host(plant="paper", position_noise_m=0.0)
    for _ in range(30):
        host.cycle(5.0, enable=1)
    y_um = round(host.emu.plant.y * 1e6)
    host.cycle(0.0, enable=0)
    assert host.config("WRITE", "POSITION_MAX_UM", y_um // 2)["status"] == "OK"
    fb = feedbacks(host.sync())[0]
    assert fb["Fault"] == 1 and host.emu.fault_name == "SENSOR_RANGE"
    host.command(0.0, 0, clear=1)  # the cause is still present: re-latched at once
    assert host.emu.fault_name == "SENSOR_RANGE"
    host.config("WRITE", "POSITION_MAX_UM", 130000)
    host.command(0.0, 0, clear=1)
    assert host.emu.fault_name == "NONE"
    assert host.config("WRITE", "SUPPLY_MIN_PA", 20_000_000)["status"] == "OK"
    host.cycle(0.0, enable=0)
    assert host.emu.fault_name == "NONE"  # supply is only checked while enabled
    host.cycle(0.0, enable=1)
    feedbacks(host.sync())
    assert host.emu.fault_name == "SUPPLY_LOW"


def test_malformed_and_fuzzed_frames_never_raise_and_are_counted(make_host):
    host = make_host()
    rng = random.Random(11)
    ids = [P.sync.frame_id, P.command.frame_id, P.config_req.frame_id, P.feedback.frame_id,
           0x7FF, 0x000, 0x123]
    sent = 0
    for _ in range(3000):
        aid = rng.choice(ids) if rng.random() < 0.7 else rng.randrange(0x800)
        n = rng.randrange(9)
        data = bytes(rng.randrange(256) for _ in range(n))
        kwargs = {}
        r = rng.random()
        if r < 0.03:
            kwargs["is_remote_frame"] = True
        elif r < 0.06:
            kwargs["is_extended_id"] = True
            aid = rng.randrange(1 << 29)
        elif r < 0.08:
            kwargs["is_error_frame"] = True
        host.send_raw(aid, data, **kwargs)
        sent += 1
        if rng.random() < 0.05:  # and some valid traffic in between
            host.cycle(rng.uniform(-24, 24), rng.randrange(2), rng.randrange(2))
            sent += 2
    emu = host.emu
    assert emu.rx_frames == sent
    handled = emu.syncs + emu.commands + emu.config_requests
    assert handled + emu.crc_errors + emu.unknown_ids + emu.ignored_frames == sent
    assert emu.crc_errors > 500 and emu.unknown_ids > 100 and emu.ignored_frames > 100
    assert emu.dlc_errors > 0


def test_run_blocks_in_recv_with_a_timeout_and_serves_a_threaded_host():
    """Real time in a background thread: the host waits (blocking) for each feedback."""
    timeouts = []

    class RecordingBus(can.interfaces.virtual.VirtualBus):
        def recv(self, timeout=None):
            timeouts.append(timeout)
            return super().recv(timeout)

    host_bus = can.Bus(interface="virtual", channel="emu-thread", receive_own_messages=False)
    emu_bus = RecordingBus(channel="emu-thread", receive_own_messages=False)
    emu = Emulator(emu_bus, EmulatorConfig(mode="realtime"), protocol=P)
    thread = emu.start_thread()
    try:
        counters = []
        for k in range(30):
            host_bus.send(can.Message(arbitration_id=P.sync.frame_id,
                                      data=P.sync.encode(k % 16), is_extended_id=False))
            while True:
                msg = host_bus.recv(2.0)
                assert msg is not None
                if msg.arbitration_id == P.feedback.frame_id:
                    counters.append(P.feedback.decode(msg.data)[3])
                    break
    finally:
        emu.stop()
        host_bus.shutdown()
        emu_bus.shutdown()
    assert counters == [k % 16 for k in range(30)]
    assert timeouts and all(t is not None and t > 0 for t in timeouts)
    assert not thread.is_alive()  # stop() ended and joined it
