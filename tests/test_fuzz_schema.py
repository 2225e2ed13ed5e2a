"""The configuration fuzzer driven by the schema: every field of rig.schema.SECTIONS, bad values.

For each field the schema declares (rig profile, experiment, plant, gains, calibration,
emulator, faults, references, command line), hypothesis draws values the field's own
declaration says are invalid — non-finite, beyond its range, of another type, a name that is
not a folder name, a file that does not exist — and puts one into an otherwise valid
configuration run through `rig.cli.main`. Each must give exit 2 and exactly one line
`rig: error: ...`, no traceback, and python-can's virtual bus class must never have been
constructed (the spy is on python-can's VirtualBus.__init__, not on rig's code).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.cli import main
from rig.schema import SECTIONS, Field, all_fields
from rig.tomlschema import read_toml
from test_fuzz_toml import dump

ROOT = Path(__file__).resolve().parent.parent
SIM_RIG = ROOT / "hil" / "rigs" / "sim.toml"
SINE = ROOT / "hil" / "experiments" / "sine.toml"
IDENTIFY = ROOT / "hil" / "experiments" / "identify.toml"
DATA = ROOT / "src" / "rig" / "data"
FIELDS = list(all_fields())


def _above(x: float | None) -> float:
    return x + max(abs(x), 1.0) * 1e-3


def _below(x: float | None) -> float:
    return x - max(abs(x), 1.0) * 1e-3


def bad_numbers(f: Field) -> st.SearchStrategy:
    """Numbers outside the field's range, non-finite numbers and other types."""
    options = [st.sampled_from([math.nan, math.inf, -math.inf, "1.0", True, [1.0]])]
    if f.hi is not None:
        options.append(st.floats(_above(f.hi), 1e300))
    if f.lo is not None:
        options.append(st.just(f.lo) if f.above else st.floats(-1e300, _below(f.lo)))
    return st.one_of(*options)


def bad_ints(f: Field) -> st.SearchStrategy:
    options = [st.sampled_from([2.5, math.nan, "3", True])]
    if f.hi is not None and f.hi < 2**62:
        options.append(st.integers(int(f.hi) + 1, 2**62))
    if f.lo is not None:
        options.append(st.integers(-(2**62), int(f.lo) - 1))
    return st.one_of(*options)


def invalid(f: Field, missing: str) -> st.SearchStrategy:
    """What the declaration of `f` refuses, by kind."""
    if f.kind == "number":
        return bad_numbers(f)
    if f.kind == "limit":
        return st.one_of(bad_numbers(f), bad_numbers(f).map(lambda v: {"value": v}))
    if f.kind == "count":
        return st.one_of(bad_ints(f), st.just({"value": 2.5}))
    if f.kind == "int":
        return bad_ints(f)
    if f.kind == "numbers":
        return st.one_of(st.just([]), st.just("1"), bad_numbers(f).map(lambda v: [v]))
    if f.kind == "names":
        return st.sampled_from([["NOPE"], 5, []])
    if f.kind == "bool":
        return st.sampled_from(["yes", 1, 0.0])
    if f.kind == "name":
        return st.sampled_from(["../../../escaped", "x" * 300, "", ".hidden", "a/b", 7])
    if f.kind == "file":
        return st.sampled_from([missing, "", 3, "x" * 300])
    if f.choices:
        return st.sampled_from(["no-such-choice", 1, ""])
    return st.sampled_from([1, "", True, ["x"]])


# Where each bench number goes on a command line (the parse refuses it before anything runs).
BENCH_ARGV = {
    "seconds": lambda v: ["check", "--seconds", v],
    "position_mm": lambda v: ["goto", "--", v],
    "speed": lambda v: ["goto", "0", "--speed", v],
    "accel": lambda v: ["center", "--accel", v],
    "hold": lambda v: ["center", "--hold", v],
    "at_mm": lambda v: ["calibrate", "--at-mm", v],
    "watchdog_ms": lambda v: ["config", "--watchdog-ms", v],
    "position_range": lambda v: ["config", "--position-range", v, "0"],
    "pressure_max_bar": lambda v: ["config", "--pressure-max-bar", v],
    "supply_min_bar": lambda v: ["config", "--supply-min-bar", v],
}


class World:
    """A valid configuration in a folder, with one field of one section set to `value`."""

    def __init__(self, tmp: Path, channel: str) -> None:
        self.tmp = tmp
        self.rig = read_toml(SIM_RIG)
        self.rig["bus"]["channel"] = channel
        self.rig["emulator"]["mode"] = "lockstep"
        self.experiment = read_toml(SINE)
        self.argv_extra: list[str] = []
        self.files: dict[str, dict] = {}

    def set(self, section: str, key: str, value) -> Path | None:
        """Put `value` where `section.key` lives; returns the file that must be named."""
        head, _, rest = section.partition(".")
        if head == "rig":
            table = self.rig
            for part in rest.split(".") if rest else ():
                if not isinstance(table.get(part), dict):
                    table[part] = {}
                table = table[part]
            table[key] = value
            return self.tmp / "rig.toml"
        if head == "experiment":
            (self.experiment if not rest else self.experiment.setdefault(rest, {}))[key] = value
            return self.tmp / "exp.toml"
        if head == "trajectory":
            self.experiment["trajectory"] = {"kind": rest, key: value}
            return self.tmp / "exp.toml"
        if head == "emulator":
            self.rig["emulator"][key] = value
            return self.tmp / "rig.toml"
        if head == "fault":
            self.rig["emulator"]["faults"] = [{"kind": rest or "estop", key: value}]
            return self.tmp / "rig.toml"
        if head == "gains":
            gains = copy.deepcopy(read_toml(DATA / "gains" / "bench.toml"))
            gains[rest][key] = value
            self.files["gains.toml"] = gains
            self.experiment["controller"] = {"name": rest, "gain_set": str(self.tmp / "gains.toml")}
            return self.tmp / "gains.toml"
        if head == "plant":
            plant = read_toml(DATA / "plants" / "paper.toml")
            (plant.setdefault(rest, {}) if rest else plant)[key] = value
            self.files["plant.toml"] = plant
            self.rig["model"] = {"plant": "plant.toml"}
            return self.tmp / "plant.toml"
        if head == "calibration":
            self.files["cal.toml"] = {key: value}
            self.rig["calibration"] = {"file": "cal.toml"}
            return self.tmp / "cal.toml"
        if section == "cli.identify":
            text = value if isinstance(value, str) else repr(value)
            return self._argv(["identify", "--lockstep", "--mass", text, "--out",
                               str(self.tmp / "run")])
        if head == "identify":
            self.experiment = read_toml(IDENTIFY)
            self.experiment.setdefault("identify", {})[key] = value
            self.identify = True
            return self.tmp / "exp.toml"
        if section == "cli.bench":
            text = value if isinstance(value, str) else repr(value)
            return self._argv(BENCH_ARGV[key](text))
        if head == "cli":
            text = value if isinstance(value, str) else repr(value)
            self.argv_extra = {"duration": ["--duration", text]}.get(key, [])
            if key == "speed":
                return self._argv(["replay", str(self.tmp), "--speed", text])
            if key == "jobs":
                return self._argv(["compare", "--jobs", text])
            return None
        raise AssertionError(f"the fuzzer does not know where section {section!r} lives")

    def _argv(self, argv: list[str]) -> None:
        self.override = argv

    def argv(self) -> list[str]:
        if getattr(self, "override", None):
            return self.override
        (self.tmp / "rig.toml").write_text(dump(self.rig))
        (self.tmp / "exp.toml").write_text(dump(self.experiment))
        for name, doc in self.files.items():
            (self.tmp / name).write_text(dump(doc))
        if getattr(self, "identify", False):
            return ["identify", str(self.tmp / "exp.toml"), "--rig", str(self.tmp / "rig.toml"),
                    "--lockstep", "--no-dashboard", "--quiet", "--out", str(self.tmp / "run")]
        return ["run", str(self.tmp / "exp.toml"), "--rig", str(self.tmp / "rig.toml"),
                "--lockstep", "--duration", "0.05", "--no-record", "--no-dashboard", "--quiet",
                "--out", str(self.tmp / "run"), *self.argv_extra]


def run_refused(capsys, argv: list[str]) -> str:
    """`rig ...` must exit 2 with one line and no traceback; returns the line."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse: its own one-line error, exit 2
        code = exc.code
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    assert code == 2, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("rig: error: ") or (
        lines[0].startswith("rig ") and ": error: argument " in lines[0]), lines[0]
    return lines[0]


FUZZ = settings(max_examples=3, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


def test_the_fuzzer_knows_every_section(tmp_path, channel):
    # A section added to the schema without a place here would go unfuzzed.
    for name, f in FIELDS:
        World(tmp_path, channel).set(name, f.key, 0)
    assert {"rig.limits", "emulator", "plant", "gains.absmc", "calibration", "fault.estop",
            "trajectory.sine", "experiment", "cli"} <= set(SECTIONS)


def test_a_valid_world_runs(tmp_path, channel, capsys, bus_spy):
    # The base the fuzzer mutates is valid: what it refuses is the value it put in.
    code = main(World(tmp_path, channel).argv())
    assert code == 0, capsys.readouterr().err
    assert bus_spy  # the spy does see python-can open the bus


@pytest.mark.parametrize(("section", "field"), FIELDS,
                         ids=[f"{name}.{f.key}" for name, f in FIELDS])
def test_every_invalid_value_is_one_line_before_the_bus(tmp_path_factory, channel, capsys,
                                                        bus_spy, section, field):
    @FUZZ
    @given(data=st.data())
    def check(data):
        tmp = tmp_path_factory.mktemp("fz")
        value = data.draw(invalid(field, str(tmp / "absent.toml")), label="value")
        world = World(tmp, channel)
        named = world.set(section, field.key, value)
        line = run_refused(capsys, world.argv())
        if named is not None:
            assert str(named) in line or named.name in line, line
        assert bus_spy == [], f"python-can opened a bus for {section}.{field.key} = {value!r}"

    check()
