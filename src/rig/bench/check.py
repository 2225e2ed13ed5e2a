"""`rig check`: the bring-up checklist, each line a measurement against the limit it must meet.

Run it before the first experiment of the day and after every fault. It opens the bus, watches
the conditioner over a second of disabled cycles (SYNC and COMMAND with Enable = 0 and 0 V, so
nothing can move), and then proves the one safety function the host cannot provide itself: the
conditioner's command watchdog. For that it enables the output at 0 V — enabled at 0 V is safe,
the valve stays centred — stops sending COMMANDs while SYNCs go on, expects the WATCHDOG fault,
and clears it with FaultClear at 0 V, disabled. Every path ends in the session's safe stop.

Everything is measured in wall time, because latency and heartbeat are wall-time properties;
on the embedded simulated rig the emulator therefore runs in real time in its own thread.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import time
from array import array
from collections.abc import Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Any

from rig.bench.configure import ConfigRequestError, request
from rig.bench.session import READ, BenchSession
from rig.config import BusSettings, RigProfile
from rig.errors import BusError
from rig.host.calibration import load_calibration
from rig.protocol.fingerprint import describe, from_config_value
from rig.record.layout import CondState

PASS, FAIL, SKIP = "PASS", "FAIL", "SKIP"

BUS = "bus"
HEARTBEAT = "heartbeat (STATUS)"
PROTOCOL = "protocol version"
CONTRACT = "contract fingerprint"
FIRMWARE = "firmware version"
FRAMES = "CRC / DLC / counters"
LATENCY = "sync→feedback latency"
POSITION = "position at rest"
PRESSURE_A = "pressure A at rest"
PRESSURE_B = "pressure B at rest"
SUPPLY = "supply pressure"
WATCHDOG = "watchdog trips"
CLEAR = "fault clear"
ITEMS = (BUS, HEARTBEAT, PROTOCOL, CONTRACT, FIRMWARE, FRAMES, LATENCY, POSITION, PRESSURE_A,
         PRESSURE_B, SUPPLY, WATCHDOG, CLEAR)

STATUS_PERIOD_S = 0.100  # dbc/README.md section 2
DEFAULT_WATCHDOG_S = 0.020  # dbc/README.md section 7, when the parameter cannot be read
DEFAULT_SUPPLY_MIN_PA = 1.0e6  # "supply present" when the profile sets no minimum
WARMUP_S = 0.2  # cycles before the window: start-up counter resyncs fall in here
ENABLE_S = 0.05  # enabled at 0 V before the commands stop
STATUS_WAIT_S = 0.25  # longest wait for the STATUS (or DIAG) that reports what just happened
FAULT_WATCHDOG = 1  # STATUS.FaultCode WATCHDOG


@dataclass(frozen=True)
class CheckLimits:
    """What each line must meet; the defaults are the contract's and the profile's."""

    latency_p50_s: float = 200e-6  # FEEDBACK within 200 µs of the SYNC (dbc/README.md §3)
    latency_p99_s: float | None = None  # None: the profile's feedback deadline D_fb
    answered_min: float = 0.99  # fraction of SYNCs answered within the wait
    heartbeat_gap_s: float = 1.5 * STATUS_PERIOD_S
    watchdog_margin_s: float = 0.010  # trip seen at most this long after the timeout
    supply_min_pa: float | None = None  # None: the profile's supply_min_pa, or 1 MPa


@dataclass(frozen=True)
class CheckRow:
    item: str
    value: str
    limit: str
    status: str
    hint: str = ""


@dataclass
class CheckReport:
    rig: str
    bus: str
    rows: list[CheckRow] = field(default_factory=list)
    figures: dict[str, float] = field(default_factory=dict)

    @property
    def failed(self) -> list[str]:
        return [row.item for row in self.rows if row.status == FAIL]

    @property
    def ok(self) -> bool:
        return not self.failed

    def row(self, item: str) -> CheckRow:
        return next(r for r in self.rows if r.item == item)


def _percentile(sorted_values: Sequence[float], q: float) -> float:
    if not sorted_values:
        return math.nan
    index = min(len(sorted_values) - 1, max(0, math.ceil(q / 100.0 * len(sorted_values)) - 1))
    return sorted_values[index]


def _bitrate_row(bus: BusSettings) -> CheckRow:
    """The bus opened; on SocketCAN the kernel's bit timing and controller state as well."""
    want = f"{bus.bitrate // 1000} kbit/s"
    if bus.interface == "virtual":
        return CheckRow(BUS, f"{bus.describe()} open (no bit timing)", want, PASS)
    if bus.interface != "socketcan":
        return CheckRow(BUS, f"{bus.describe()} open, bitrate set by python-can", want, PASS)
    try:
        out = subprocess.run(["ip", "-details", "-json", "link", "show", "dev", bus.channel],
                             capture_output=True, text=True, timeout=2.0, check=True).stdout
        info = json.loads(out)[0].get("linkinfo", {})
    except (OSError, subprocess.SubprocessError, ValueError, IndexError):
        return CheckRow(BUS, f"{bus.describe()} open, bit timing not readable", want, PASS)
    if info.get("info_kind") != "can":
        return CheckRow(BUS, f"{bus.describe()} open ({info.get('info_kind', '?')}, no bit "
                             "timing)", want, PASS)
    data = info.get("info_data", {})
    rate = data.get("bittiming", {}).get("bitrate")
    state = data.get("state", "?")
    value = f"{bus.describe()} {rate // 1000 if rate else '?'} kbit/s, {state}"
    if rate != bus.bitrate:
        return CheckRow(BUS, value, want, FAIL,
                        f"ip link set {bus.channel} down; ip link set {bus.channel} up type can "
                        f"bitrate {bus.bitrate}")
    if state in ("BUS-OFF", "ERROR-PASSIVE"):
        return CheckRow(BUS, value, f"{want}, ERROR-ACTIVE", FAIL,
                        "bus errors: check 120 Ω termination at both ends and CAN_H/CAN_L/GND")
    return CheckRow(BUS, value, want, PASS)


def probe_watchdog(session: BenchSession, max_s: float,
                   wait_s: float | None = None) -> tuple[bool, float | None]:
    """Enable at 0 V, then SYNCs without COMMANDs until the FEEDBACK shows a fault.

    Returns (the output enabled, seconds from the last COMMAND to the fault or None when none
    came within `max_s`); without a trip the output is disabled again at once.
    """
    drv = session.driver
    enabled = False
    for _ in range(round(ENABLE_S / session.period)):
        session.cycle(0.0, True, wait_s=wait_s)
        enabled = enabled or drv.feedback.enabled
    if not enabled or drv.fault:
        session.cycle(0.0, False, wait_s=wait_s)
        return False, None
    last_command = session.now()
    while session.now() - last_command <= max_s:
        session.cycle(command=False, wait_s=wait_s)
        if drv.fault:
            return True, session.now() - last_command
    session.cycle(0.0, False, wait_s=wait_s)
    return True, None


def run_check(rig: RigProfile, *, faults: Sequence[dict[str, Any]] | None = None,
              seconds: float = 1.0, limits: CheckLimits | None = None) -> CheckReport:
    """Run the checklist on `rig` (emulator `faults` appended on a simulated rig)."""
    limits = limits or CheckLimits()
    report = CheckReport(rig.name, rig.bus.describe())
    session = BenchSession(rig, faults=faults)
    with ExitStack() as stack:
        try:
            stack.enter_context(session)
        except BusError as exc:
            report.rows.append(CheckRow(BUS, str(exc), "opens", FAIL,
                                        f"is {rig.bus.channel} up? `ip link show "
                                        f"{rig.bus.channel}`, adapter plugged in?"))
            report.rows += [CheckRow(item, "not measured", "–", SKIP) for item in ITEMS[1:]]
            return report
        report.rows.append(_bitrate_row(rig.bus))
        _Checklist(session, rig, limits, report).run(seconds)
    report.rows.sort(key=lambda row: ITEMS.index(row.item))  # the checklist's reading order
    return report


class _Checklist:
    """The measurement phases of one check, in order, on one open session."""

    def __init__(self, session: BenchSession, rig: RigProfile, limits: CheckLimits,
                 report: CheckReport) -> None:
        self.s = session
        self.drv = session.driver
        self.rig = rig
        self.limits = limits
        self.report = report
        # Late FEEDBACK is measured, not missed: wait for it almost to the next tick.
        self.wait_s = 0.9 * session.period

    def add(self, item: str, value: str, limit: str, ok: bool | None, hint: str = "") -> None:
        status = SKIP if ok is None else (PASS if ok else FAIL)
        self.report.rows.append(CheckRow(item, value, limit, status, hint if ok is False else ""))

    def read(self, name: str) -> int | None:
        try:
            return request(self.s, READ, name).value
        except ConfigRequestError:
            return None

    def run(self, seconds: float) -> None:
        proto_cfg = self.read("PROTOCOL_VERSION")
        contract_cfg = self.read("CONTRACT_FINGERPRINT")
        firmware_cfg = self.read("FIRMWARE_VERSION")
        watchdog_us = self.read("WATCHDOG_TIMEOUT_US")
        self.s.idle(WARMUP_S, wait_s=self.wait_s)
        self.window(seconds)
        self.versions(proto_cfg, firmware_cfg)
        same_contract = self.contract(contract_cfg)
        tripped = self.watchdog(watchdog_us, same_contract)
        self.clear(tripped)

    # ------------------------------------------------------------------ disabled window
    def window(self, seconds: float) -> None:
        s, drv = self.s, self.drv
        n = max(1, round(seconds / s.period))
        lat = array("d", bytes(8 * n))
        ys = array("d", bytes(8 * n))
        pas = array("d", bytes(8 * n))
        pbs = array("d", bytes(8 * n))
        supply = array("d", bytes(8 * n))
        # Before the first `rig calibrate` the check reads raw values (nothing moves here).
        calibrate = load_calibration(self.rig.calibration_file, missing_ok=True).apply
        host0 = (drv.crc_errors, drv.errors.dlc_errors, s.slow_counter_errors)
        cond0 = (drv.reported.crc_errors, drv.reported.counter_errors, drv.reported.late_commands)
        diag0 = s.diag_frames
        hb, hb_times = drv.heartbeats, []
        answered = 0
        t_start = time.monotonic()
        for _ in range(n):
            if s.cycle(wait_s=self.wait_s):
                lat[answered] = s.last_latency
                ys[answered], pas[answered], pbs[answered] = calibrate(
                    drv.position, drv.pressure_a, drv.pressure_b)
                supply[answered] = drv.supply_pressure
                answered += 1
            if drv.heartbeats != hb:
                hb = drv.heartbeats
                hb_times.append(drv.reported.heartbeat_time)
        t_end = time.monotonic()
        # The DIAG that covers the window's last cycles comes up to 100 ms later.
        diag_end = s.diag_frames
        deadline = time.monotonic() + STATUS_WAIT_S
        while s.diag_frames == diag_end and time.monotonic() < deadline:
            s.cycle(wait_s=self.wait_s)
        self.heartbeat(hb_times, t_start, t_end, seconds)
        self.frames(host0, cond0, s.diag_frames - diag0)
        self.latency(sorted(lat[:answered]), answered, n)
        self.sensors(ys[:answered], pas[:answered], pbs[:answered], supply[:answered])

    def heartbeat(self, times: list[float], t_start: float, t_end: float,
                  seconds: float) -> None:
        lim = self.limits.heartbeat_gap_s
        limit = f"every {STATUS_PERIOD_S * 1e3:.0f} ms (gap ≤ {lim * 1e3:.0f} ms)"
        if not times:
            self.add(HEARTBEAT, f"no STATUS in {seconds:g} s", limit, False,
                     "conditioner not powered, on another bus, or another bitrate: "
                     "`candump can0` should show 110# every 100 ms")
            return
        edges = [t_start, *times, t_end]
        gap = max(b - a for a, b in itertools.pairwise(edges))
        self.report.figures["heartbeat_max_gap_ms"] = gap * 1e3
        self.add(HEARTBEAT, f"{len(times)} STATUS, longest gap {gap * 1e3:.0f} ms", limit,
                 gap <= lim, "STATUS frames missing: bus load or errors (`ip -s link show`), "
                             "or the conditioner is resetting")

    def frames(self, host0: tuple[int, int, int], cond0: tuple[int, int, int],
               diags: int) -> None:
        drv = self.drv
        crc, dlc, cnt = (drv.crc_errors - host0[0], drv.errors.dlc_errors - host0[1],
                         self.s.slow_counter_errors - host0[2])
        c_crc, c_cnt, c_late = (drv.reported.crc_errors - cond0[0],
                                drv.reported.counter_errors - cond0[1],
                                drv.reported.late_commands - cond0[2])
        value = (f"host CRC {crc}, DLC {dlc}, counter {cnt}; conditioner CRC {c_crc}, "
                 f"counter {c_cnt} (late commands {c_late})")
        if diags == 0:
            self.add(FRAMES, f"host CRC {crc}, DLC {dlc}, counter {cnt}; no DIAG frame",
                     "all 0, DIAG every 100 ms", False,
                     "the conditioner sends no DIAG (0x111): firmware or bus filter")
            return
        self.add(FRAMES, value, "all 0", crc + dlc + cnt + c_crc + c_cnt == 0,
                 "corrupted frames: termination (120 Ω at both ends), cable, ground, or a "
                 "second node sending the same identifiers")

    def latency(self, lat: list[float], answered: int, n: int) -> None:
        lim = self.limits
        p99_lim = lim.latency_p99_s if lim.latency_p99_s is not None else (
            self.rig.cycle.feedback_deadline_s)
        p50, p99 = _percentile(lat, 50), _percentile(lat, 99)
        figures = self.report.figures
        figures.update(latency_p50_us=p50 * 1e6, latency_p99_us=p99 * 1e6,
                       latency_max_us=(lat[-1] if lat else math.nan) * 1e6,
                       answered_fraction=answered / n)
        limit = f"p50 ≤ {lim.latency_p50_s * 1e6:.0f} µs, p99 ≤ {p99_lim * 1e6:.0f} µs"
        if not lat:
            self.add(LATENCY, f"no FEEDBACK answered {n} SYNCs", limit, False,
                     "the conditioner does not answer SYNC (0x010): wiring, node id, firmware")
            return
        value = (f"p50 {p50 * 1e6:.0f} µs, p99 {p99 * 1e6:.0f} µs "
                 f"({answered}/{n} answered)")
        ok = p50 <= lim.latency_p50_s and p99 <= p99_lim and answered >= lim.answered_min * n
        self.add(LATENCY, value, limit, ok,
                 "slow FEEDBACK: conditioner firmware timing or bus load (good p50 with a bad "
                 "p99: the host's own jitter, a loaded machine)")

    def sensors(self, ys: array, pas: array, pbs: array, supply: array) -> None:
        lim = self.rig.limits
        p_max = lim.pressure_max_pa.value
        rail = self.s.protocol.feedback.signals["PressureA"].maximum
        if not len(ys):
            for item in (POSITION, PRESSURE_A, PRESSURE_B, SUPPLY):
                self.add(item, "no FEEDBACK", "–", None)
            return
        lo, hi = lim.position_min_m.value, lim.position_max_m.value
        mean_y = sum(ys) / len(ys)
        codes = len(set(ys))
        value = f"{mean_y * 1e3:.3f} mm ({min(ys) * 1e3:.3f} … {max(ys) * 1e3:.3f}), {codes} codes"
        limit = f"{lo * 1e3:.1f} … {hi * 1e3:.1f} mm, live"
        if codes == 1:
            self.add(POSITION, value, limit, False,
                     "the reading never changes: a frozen A/D or a disconnected transducer")
        else:
            self.add(POSITION, value, limit, lo <= min(ys) and max(ys) <= hi,
                     "outside the soft limits: move the piston into the stroke, or "
                     "`rig calibrate` if the zero is wrong")
        for item, values in ((PRESSURE_A, pas), (PRESSURE_B, pbs)):
            top = max(values)
            codes = len(set(values))
            value = f"{sum(values) / len(values) * 1e-5:.2f} bar (max {top * 1e-5:.2f}), " \
                    f"{codes} codes"
            limit = f"0 … {p_max * 1e-5:.0f} bar, live"
            if top >= rail:
                self.add(item, value, limit, False,
                         "at the sensor's upper rail: a broken sensor or an open wire")
            elif codes == 1 and top > 0.0:
                self.add(item, value, limit, False,
                         "the reading never changes: a frozen A/D or a disconnected sensor")
            else:
                self.add(item, value, limit, top <= p_max,
                         "pressure above the limit at rest: a blocked line or a bad offset")
        s_min = self.limits.supply_min_pa
        if s_min is None:
            s_min = lim.supply_min_pa.value if lim.supply_min_pa.value > 0 else (
                DEFAULT_SUPPLY_MIN_PA)
        limit = f"≥ {s_min * 1e-5:.0f} bar"
        if any(v != v for v in supply):
            self.add(SUPPLY, "no AUX frame", limit, False,
                     "the conditioner sends no AUX (0x100): supply pressure unknown")
            return
        low = min(supply)
        self.add(SUPPLY, f"{low * 1e-5:.1f} bar (lowest)", limit, low >= s_min,
                 "supply pressure missing: is the pump on and the supply valve open?")

    # ------------------------------------------------------------------ versions
    def versions(self, proto_cfg: int | None, firmware_cfg: int | None) -> None:
        drv, cond = self.drv, self.rig.conditioner
        want = self.s.protocol.version  # the host's DBC's
        if drv.heartbeats:
            proto, fw, source = drv.reported.protocol_version, drv.reported.firmware, "STATUS"
        else:
            proto = proto_cfg
            fw = (firmware_cfg >> 8, firmware_cfg & 0xFF) if firmware_cfg is not None else None
            source = "CONFIG_REPLY"
        if proto is None:
            self.add(PROTOCOL, "not reported (no STATUS, no CONFIG_REPLY)",
                     str(want), False,
                     "the conditioner answers neither STATUS nor CONFIG_REQ")
        else:
            self.add(PROTOCOL, f"{proto} ({source})", str(want), proto == want,
                     "host and firmware speak different contracts: update one of them "
                     "(dbc/README.md)")
        need = ".".join(map(str, cond.firmware_min))
        if fw is None:
            self.add(FIRMWARE, "not reported", f"≥ {need}", False,
                     "the conditioner answers neither STATUS nor CONFIG_REQ")
        else:
            self.add(FIRMWARE, f"{fw[0]}.{fw[1]} ({source})", f"≥ {need}",
                     tuple(fw) >= cond.firmware_min,
                     "conditioner firmware too old for this rig profile: update it")

    def contract(self, value: int | None) -> bool:
        """The conditioner's contract fingerprint against the host DBC's; True when equal."""
        protocol = self.s.protocol
        mine = describe(protocol.fingerprint)
        theirs = None if value is None else describe(from_config_value(value))
        self.add(CONTRACT, f"{theirs} (CONFIG_REPLY)" if theirs else "not reported",
                 f"{mine} ({protocol.path})", theirs == mine,
                 "the firmware was built from another DBC than the host's: the same bits "
                 "would mean different values; rebuild one from the other's DBC "
                 "(dbc/README.md section 9)")
        return theirs == mine

    # ------------------------------------------------------------------ watchdog
    def watchdog(self, watchdog_us: int | None, same_contract: bool = True) -> bool:
        """Enable at 0 V, stop the COMMANDs, expect WATCHDOG; True when it tripped.

        Not with another frame contract: the host enables nothing it cannot read right.
        """
        s, drv = self.s, self.drv
        timeout = watchdog_us * 1e-6 if watchdog_us is not None else DEFAULT_WATCHDOG_S
        source = "" if watchdog_us is not None else " (default, not readable)"
        margin = self.limits.watchdog_margin_s
        limit = f"≤ {(timeout + margin) * 1e3:.0f} ms (timeout {timeout * 1e3:g} ms{source})"
        if not same_contract:
            self.add(WATCHDOG, "not tested: the frame contracts differ", limit, False,
                     "the host does not enable a conditioner with another contract")
            return False
        enabled, trip = probe_watchdog(s, timeout + margin, self.wait_s)
        if not enabled:
            what = f"fault {drv.fault_name} latched" if drv.fault else "output never enabled"
            self.add(WATCHDOG, f"not tested: {what}", limit, False,
                     "the conditioner refuses Enable at 0 V: e-stop open or a latched fault")
            return False
        if trip is None:
            self.add(WATCHDOG, f"no fault {(timeout + margin) * 1e3:.0f} ms after the last "
                               "COMMAND", limit, False,
                     "the watchdog does not trip: firmware watchdog disabled or broken — do "
                     "not run experiments")
            return False
        self.report.figures["watchdog_trip_ms"] = trip * 1e3
        hb = drv.heartbeats
        deadline = time.monotonic() + STATUS_WAIT_S
        while drv.heartbeats == hb and time.monotonic() < deadline:
            s.cycle(0.0, False, wait_s=self.wait_s)
        code = drv.fault_name if drv.heartbeats != hb else "FaultCode not seen (no STATUS)"
        value = f"tripped {trip * 1e3:.0f} ms after the last COMMAND; {code}"
        ok = (drv.feedback.watchdog_tripped and trip <= timeout + margin
              and (drv.heartbeats == hb or drv.fault_code == FAULT_WATCHDOG))
        self.add(WATCHDOG, value, limit, ok,
                 "a fault latched, but not WATCHDOG: see STATUS.FaultCode (faults.md)")
        return True

    def clear(self, tripped: bool) -> None:
        s, drv = self.s, self.drv
        limit = "DISABLED, no fault"
        if not tripped:
            self.add(CLEAR, "not tested (no fault to clear)", limit, None)
            return
        s.cycle(0.0, False, fault_clear=True, wait_s=self.wait_s)
        hb = drv.heartbeats
        deadline = time.monotonic() + STATUS_WAIT_S
        s.cycle(0.0, False, wait_s=self.wait_s)
        while drv.heartbeats == hb and time.monotonic() < deadline:
            s.cycle(0.0, False, wait_s=self.wait_s)
        seen = drv.heartbeats != hb
        state = f"{drv.state_name}, {drv.fault_name}" if seen else "no STATUS"
        value = (f"FEEDBACK fault={int(drv.fault)} enabled={int(drv.feedback.enabled)}; {state}")
        ok = not drv.fault and not drv.feedback.enabled and (
            not seen or (drv.state == CondState.DISABLED and drv.fault_code == 0))
        self.add(CLEAR, value, limit, ok,
                 "FaultClear (0 V, disabled) did not clear: the cause is still present "
                 "(e-stop, sensor range) — see faults.md")
