"""`rig config`: checked CONFIG_REQ round trips that change how the conditioner behaves.

Lockstep on the in-process emulator: the watchdog's trip time is counted in cycles, so the
assertions on it are exact, not wall-clock timing.
"""

from __future__ import annotations

import pytest

from rig.bench.check import probe_watchdog
from rig.bench.configure import ConfigRequestError, read_all, request, write_params
from rig.bench.session import READ, WRITE, BenchSession
from test_bench_support import rig_toml, run_cli, sim_rig


def test_watchdog_round_trip_changes_the_trip_time(channel):
    with BenchSession(sim_rig(channel), lockstep=True) as session:
        period = session.period
        enabled, trip = probe_watchdog(session, max_s=0.2)
        assert enabled and trip == pytest.approx(0.020, abs=2 * period)  # the default
        session.cycle(fault_clear=True)
        session.idle(0.01)
        assert not session.driver.fault

        (old, new), = write_params(session, {"WATCHDOG_TIMEOUT_US": 50_000})
        assert (old.value, new.value) == (20_000, 50_000)
        assert new.shown == "50 ms"
        assert request(session, READ, "WATCHDOG_TIMEOUT_US").value == 50_000
        assert session.emulator.watchdog_s == pytest.approx(0.050)

        enabled, trip = probe_watchdog(session, max_s=0.2)
        assert enabled and trip == pytest.approx(0.050, abs=2 * period)
        assert session.driver.feedback.watchdog_tripped


def test_read_all_lists_every_parameter_with_its_default(channel):
    with BenchSession(sim_rig(channel), lockstep=True) as session:
        values = {p.name: p for p in read_all(session)}
        protocol = session.protocol
    assert values["WATCHDOG_TIMEOUT_US"].value == 20_000
    assert values["POSITION_MAX_UM"].shown == "130 mm"
    assert values["SUPPLY_MIN_PA"].shown == "50 bar"
    assert values["PROTOCOL_VERSION"].value == protocol.version == 2
    assert values["FIRMWARE_VERSION"].shown == "1.0"
    assert values["CONTRACT_FINGERPRINT"].shown == f"0x{protocol.fingerprint:08X}"
    assert len(values) == 9


def test_moving_the_position_range_above_its_maximum_writes_max_first(channel):
    with BenchSession(sim_rig(channel), lockstep=True) as session:
        write_params(session, {"POSITION_MIN_UM": 10_000, "POSITION_MAX_UM": 20_000})
        changes = write_params(session, {"POSITION_MIN_UM": 50_000, "POSITION_MAX_UM": 60_000})
        assert [new.name for _, new in changes] == ["POSITION_MAX_UM", "POSITION_MIN_UM"]
        assert (session.emulator.position_min_m, session.emulator.position_max_m) == (
            pytest.approx(0.05), pytest.approx(0.06))


@pytest.mark.parametrize(("op", "name", "value", "why"), [
    (WRITE, "WATCHDOG_TIMEOUT_US", 0, "OUT_OF_RANGE"),
    (WRITE, "PROTOCOL_VERSION", 2, "READ_ONLY"),
    (WRITE, "POSITION_MIN_UM", 200_000, "OUT_OF_RANGE"),
])
def test_refusals_are_one_line_errors_and_change_nothing(channel, op, name, value, why):
    with BenchSession(sim_rig(channel), lockstep=True) as session:
        before = request(session, READ, name).value
        with pytest.raises(ConfigRequestError, match=why) as info:
            request(session, op, name, value)
        assert "\n" not in str(info.value)
        assert request(session, READ, name).value == before


def test_writes_are_refused_while_enabled(channel):
    with BenchSession(sim_rig(channel), lockstep=True) as session:
        session.idle(0.002, enable=True)  # enabled at 0 V; FEEDBACK shows it a cycle later
        assert session.driver.feedback.enabled
        with pytest.raises(ConfigRequestError, match="NOT_WHILE_ENABLED"):
            request(session, WRITE, "WATCHDOG_TIMEOUT_US", 30_000)


def test_an_unanswered_request_is_an_error(channel):
    rig = sim_rig(channel, emulator={"faults": [{"kind": "silent"}]})
    with BenchSession(rig, lockstep=True) as session, pytest.raises(
            ConfigRequestError, match="no CONFIG_REPLY"):
        request(session, READ, "WATCHDOG_TIMEOUT_US")


def test_cli_reads_writes_and_fails_with_exit_1(channel, tmp_path, capsys):
    path = rig_toml(tmp_path / "rig.toml", channel)
    assert run_cli(["config", "--rig", str(path)]) == 0
    assert "WATCHDOG_TIMEOUT_US" in capsys.readouterr().out
    assert run_cli(["config", "--rig", str(path), "--watchdog-ms", "35",
                    "--pressure-max-bar", "200"]) == 0
    out = capsys.readouterr().out
    assert "35 ms" in out and "200 bar" in out
    assert run_cli(["config", "--rig", str(path), "--position-range", "-140", "100"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("rig: error: config write POSITION_MIN_UM") and "\n" not in err
    assert run_cli(["config", "--rig", str(path), "--position-range", "10", "-10"]) == 2
