"""The [emulator] table of a rig profile: strict parsing with one-line errors."""

from __future__ import annotations

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import pytest

from rig.emulator import EmulatorConfig, EmulatorConfigError, emulator_config_from_table

PROFILE = """
[bus]
interface = "virtual"
channel = "rig"

[emulator]
plant = "paper"
mode = "lockstep"
seed = 5
watchdog_s = 0.05
dead_time_s = 0.0002
position_noise_m = 0

[[emulator.faults]]
at_s = 2.0
kind = "drop_feedback"
count = 5

[[emulator.faults]]
at_s = 1
kind = "load_force"
profile = "sine"
amplitude_N = 300
frequency_hz = 2
"""


def test_a_profile_table_parses_into_the_config():
    table = tomllib.loads(PROFILE)["emulator"]
    config = emulator_config_from_table(table, "hil/x.toml")
    assert (config.plant, config.mode, config.seed) == ("paper", "lockstep", 5)
    assert config.watchdog_s == 0.05 and config.dead_time_s == 0.0002
    assert config.position_noise_m == 0.0 and config.pressure_noise_Pa == 400.0
    drop, load = config.faults
    assert (drop.kind, drop.at_s, drop.count, drop.duration_s) == ("drop_feedback", 2.0, 5, None)
    assert load.params["amplitude_N"] == 300.0 and load.params["profile"] == "sine"
    assert emulator_config_from_table({}, "x") == EmulatorConfig()


@pytest.mark.parametrize(("table", "message"), [
    ({"wathcdog_s": 0.1}, "hil/x.toml: emulator.wathcdog_s: unknown key"),
    ({"seed": 1.5}, "hil/x.toml: emulator.seed: expected a whole number"),
    ({"watchdog_s": "20ms"}, "hil/x.toml: emulator.watchdog_s: expected a number in s"),
    ({"mode": "fast"}, "hil/x.toml: emulator.mode: 'fast' is not one of lockstep, realtime"),
    ({"dead_time_s": 0.002}, "hil/x.toml: emulator.dead_time_s: must be shorter"),
    ({"faults": [{"kind": "boom"}]}, "emulator.faults[0]: kind: unknown fault 'boom'"),
    ({"faults": [{"kind": "estop", "count": 2}]}, "estop: count: unknown parameter"),
    ({"faults": [{"kind": "drop_feedback", "count": 0}]}, "drop_feedback: count: 0 is outside"),
    ({"faults": [{"kind": "corrupt_crc", "frames": ["SYNC"]}]}, "'SYNC' is not one of FEEDBACK"),
    ({"faults": {"kind": "estop"}}, "faults: must be an array of tables"),
])
def test_bad_tables_raise_one_line_naming_source_and_key(table, message):
    with pytest.raises(EmulatorConfigError) as info:
        emulator_config_from_table(table, "hil/x.toml")
    text = str(info.value)
    assert message in text and "\n" not in text and text.startswith("hil/x.toml")
