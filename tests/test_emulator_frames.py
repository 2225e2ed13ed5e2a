"""The emulator's frame I/O as a unit: the slow-frame schedule (no bus) and FrameIO's receive
and transmit accounting on a python-can virtual bus with the real codec."""

from __future__ import annotations

import itertools
import os

import can
import pytest

from rig.emulator.config import EmulatorConfig
from rig.emulator.frames import (
    AUX,
    AUX_PERIOD_S,
    DIAG,
    QUIET_AFTER_SYNC_S,
    STATUS,
    STATUS_PERIOD_S,
    FrameIO,
    SlowSchedule,
)
from rig.emulator.injection import Injector
from rig.emulator.machine import Limits, StateMachine
from rig.emulator.stepping import PlantStepper, Sensors
from rig.plant import Plant, load_plant
from rig.protocol import load_protocol

PROTOCOL = load_protocol()
_channels = itertools.count()


def test_everything_is_due_at_start_then_each_frame_at_its_period():
    s = SlowSchedule()
    assert s.due(1e-9) == AUX | STATUS | DIAG
    sent = {AUX: 0, STATUS: 0, DIAG: 0}
    for k in range(1, 1001):  # 1 s in 1 ms steps
        due = s.due(k * 1e-3 + 1e-9)
        for bit in sent:
            sent[bit] += bool(due & bit)
    assert sent == {AUX: 100, STATUS: 10, DIAG: 10}
    assert s.next == min(s.next_aux, s.next_status, s.next_diag)


def test_nothing_is_due_before_next():
    s = SlowSchedule()
    s.due(0.0)
    assert s.next == pytest.approx(AUX_PERIOD_S)
    assert s.due(AUX_PERIOD_S * 0.99) == 0
    assert s.due(AUX_PERIOD_S) == AUX


def test_a_late_frame_is_rescheduled_a_period_from_now_not_in_a_burst():
    s = SlowSchedule()
    s.due(0.0)
    late = 0.35
    assert s.due(late) == AUX | STATUS | DIAG
    assert s.next_aux == pytest.approx(late + AUX_PERIOD_S)
    assert s.next_status == pytest.approx(late + STATUS_PERIOD_S)
    assert s.due(late + 1e-4) == 0


class Wired:
    """FrameIO with its neighbours, wired as the Emulator does, on a virtual bus."""

    def __init__(self, mode: str = "lockstep") -> None:
        channel = f"emu-frames-{os.getpid()}-{next(_channels)}"
        self.host = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.node = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        cfg = EmulatorConfig(mode=mode, error_limit=3)
        params = load_plant(cfg.plant)
        self.plant = plant = Plant(params, dt=cfg.plant_dt, y0=cfg.y0)
        active: dict = {}
        self.machine = machine = StateMachine(PROTOCOL, cfg, Limits(cfg), plant, active)
        sensors = Sensors(PROTOCOL, cfg, plant)
        self.injector = injector = Injector(cfg.faults, active, machine, sensors, params)
        self.stepper = PlantStepper(cfg, plant, machine, injector, lambda: 0.0)
        self.io = FrameIO(self.node, PROTOCOL, cfg, machine, self.stepper, sensors, injector)
        injector.attach(self.io)

    def received(self) -> list[str]:
        names = []
        msg = self.host.recv(0.0)
        while msg is not None:
            names.append(PROTOCOL.by_id[msg.arbitration_id].name)
            msg = self.host.recv(0.0)
        return names

    def close(self) -> None:
        self.host.shutdown()
        self.node.shutdown()


@pytest.fixture
def wired():
    w = Wired()
    yield w
    w.close()


def test_periodic_sends_the_due_slow_frames_with_their_own_counters(wired):
    wired.io.periodic()
    assert sorted(wired.received()) == ["AUX", "DIAG", "STATUS"]
    wired.plant.time = AUX_PERIOD_S
    wired.io.periodic()
    assert wired.received() == ["AUX"]
    schedule = wired.io.schedule
    assert (schedule.aux_counter, schedule.status_counter, schedule.diag_counter) == (2, 1, 1)
    assert wired.io.tx_frames == 4


def test_real_time_slow_frames_wait_for_the_command_or_the_quiet_time():
    w = Wired(mode="realtime")
    try:
        w.stepper.at_sync()  # a SYNC at t = 0: its COMMAND has not come yet
        w.io.periodic()
        assert w.received() == []
        w.plant.time = QUIET_AFTER_SYNC_S
        w.io.periodic()
        assert sorted(w.received()) == ["AUX", "DIAG", "STATUS"]
    finally:
        w.close()


def test_feedback_carries_the_counter_and_the_state_bits(wired):
    wired.machine.apply(1.0, 1, 0)
    wired.io.send_feedback(11)
    msg = wired.host.recv(0.0)
    values = PROTOCOL.feedback.decode(msg.data)
    assert values[3] == 11 and values[4] and not values[5]
    assert wired.io.feedbacks_sent == 1


def test_a_bad_crc_or_dlc_is_discarded_counted_and_latches_at_the_limit(wired):
    good = PROTOCOL.sync.encode(7)
    bad = good[:-1] + bytes((good[-1] ^ 0xFF,))
    assert wired.io.decode(PROTOCOL.sync, good) is not None
    assert wired.io.decode(PROTOCOL.sync, bad) is None
    assert wired.io.decode(PROTOCOL.sync, good[:-1]) is None
    assert (wired.machine.limits.crc_errors, wired.io.dlc_errors) == (2, 1)
    assert PROTOCOL.status.choice("FaultCode", wired.machine.fault_code) == "NONE"
    wired.io.decode(PROTOCOL.sync, bad)
    assert PROTOCOL.status.choice("FaultCode", wired.machine.fault_code) == "CRC_ERRORS"


def test_a_silent_node_sends_nothing_and_counts_what_it_suppressed(wired):
    wired.injector.inject("silent", 0.0)
    wired.io.periodic()
    wired.io.send_feedback(0)
    assert wired.received() == []
    assert (wired.io.suppressed_frames, wired.io.tx_frames) == (4, 0)
