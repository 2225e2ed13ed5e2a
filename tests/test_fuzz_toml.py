"""Fuzzing the configuration: mutated rig profiles and experiments through `rig run`.

Each example starts from a shipped file (hil/rigs/*.toml, hil/experiments/*.toml), applies one
to three mutations — drop a key, change a value's type, set an extreme or NaN-like value,
replace a table by a scalar, add an unknown key — and may truncate the text. Through
`rig.cli.main` the result must be either a valid run (lockstep, 0.05 s, no recorder: exit 0 or
1 with its summary.json) or exactly one line `rig: error: ...` naming the file, with exit 2;
never a traceback.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import re
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.cli import main
from rig.tomlschema import read_toml, tomllib

HIL = Path(__file__).resolve().parent.parent / "hil"
RIGS = sorted((HIL / "rigs").glob("*.toml"))
EXPERIMENTS = sorted((HIL / "experiments").glob("*.toml"))
_examples = itertools.count()

VALUES = [0, -1, 1, 10**12, -(10**12), 2**63 - 1, 1e308, -1e308, 1e-308, -0.0, math.nan,
          math.inf, -math.inf, "", "NaN", "inf", "-1", "x" * 300, True, False, [], [1, "a"],
          {}, {"value": -1.0, "action": "stop"}, {"kind": "estop"}]


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    return "[" + ", ".join(_value(x) for x in v) + "]"


def dump(doc: dict) -> str:
    """TOML text: top-level scalars, then one [table] per table (deeper levels inline)."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"\n[{_key(k)}]")
            lines += [f"{_key(kk)} = {_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def _slots(node, out: list) -> list:
    """Every (container, key) in the document, depth first."""
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for key, value in items:
        out.append((node, key))
        if isinstance(value, (dict, list)):
            _slots(value, out)
    return out


def mutate(doc: dict, data) -> dict:
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        slots = _slots(doc, [])
        op = data.draw(st.sampled_from(("drop", "value", "unknown")), label="op")
        if op == "unknown" or not slots:
            tables = [doc] + [c[k] for c, k in slots if isinstance(c[k], dict)]
            data.draw(st.sampled_from(tables), label="table")["zz_unknown"] = 1
            continue
        container, key = data.draw(st.sampled_from(slots), label="slot")
        if op == "drop" and isinstance(container, dict):
            del container[key]
        else:
            # a copy: a later mutation must not change the shared VALUES (hypothesis then
            # replays a different document and reports its strategy as flaky)
            container[key] = copy.deepcopy(data.draw(st.sampled_from(VALUES), label="value"))
    return doc


FUZZ = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


def _base(path: Path, channel: str) -> dict:
    """A shipped rig profile, with a short lockstep wait (a mutation that removes the bus or
    the emulator leaves a bus where nothing answers, and the pre-roll waits lockstep_timeout_s
    per SYNC before it says so); the sim rig on a channel of its own."""
    doc = read_toml(path)
    if path.name == "sim.toml":
        doc["bus"]["channel"] = channel
    doc.setdefault("cycle", {})["lockstep_timeout_s"] = 0.02
    return doc


def _check(capsys, tmp: Path, mutated: Path, argv: list[str]) -> None:
    out = tmp / "run"
    code = main(["run", *argv, "--lockstep", "--duration", "0.05", "--no-record",
                 "--no-dashboard", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if code in (0, 1):
        assert err == "", err
        summary = json.loads((out / "summary.json").read_text())
        assert (code == 0) == (summary["exit"] == "completed")
        return
    assert code == 2, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("rig: error: ")
    # It names the file (a valid profile whose bus cannot be opened names the file and the bus).
    assert str(mutated) in lines[0], lines[0]


@FUZZ
@given(base=st.sampled_from(RIGS), cut=st.one_of(st.none(), st.floats(0.0, 1.0)),
       data=st.data())
def test_mutated_rig_profiles_run_or_fail_in_one_line(tmp_path, capsys, channel, base, cut,
                                                      data):
    tmp = tmp_path / str(next(_examples))
    tmp.mkdir()
    doc = _base(base, channel)
    text = dump(mutate(doc, data))
    if cut is not None:
        text = text[: int(cut * len(text))]
    rig = tmp / base.name
    rig.write_text(text)
    _check(capsys, tmp, rig, [str(HIL / "experiments" / "sine.toml"), "--rig", str(rig)])


@FUZZ
@given(base=st.sampled_from(EXPERIMENTS), cut=st.one_of(st.none(), st.floats(0.0, 1.0)),
       data=st.data())
def test_mutated_experiments_run_or_fail_in_one_line(tmp_path, capsys, channel, base, cut,
                                                     data):
    tmp = tmp_path / str(next(_examples))
    tmp.mkdir()
    rig = tmp / "rig.toml"
    rig.write_text(dump(_base(HIL / "rigs" / "sim.toml", channel)))
    text = dump(mutate(read_toml(base), data))
    if cut is not None:
        text = text[: int(cut * len(text))]
    experiment = tmp / base.name
    experiment.write_text(text)
    _check(capsys, tmp, experiment, [str(experiment), "--rig", str(rig)])


def test_the_shipped_files_round_trip_through_the_writer():
    # The mutations above are only as good as the TOML they are written back as.
    for path in RIGS + EXPERIMENTS:
        doc = read_toml(path)
        assert tomllib.loads(dump(doc)) == doc, path
