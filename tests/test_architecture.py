"""The import rules of docs/architecture.md, read from the source: who may import whom.

The leaves (protocol, record, plant) are loaded by processes and programs that must not load
the host; the emulator stands for firmware that knows the host only through the DBC; commands
are the edge, so nothing below them may need argparse or a terminal.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

import rig

SRC = pathlib.Path(rig.__file__).parent
COMMANDS = ("rig.cli", "rig.commands", "rig.compare", "rig.bench", "rig.identify", "rig.margins",
            "rig.tune")
# The foundation every room may use: the error base and the configuration schema. It imports
# nothing of ours but itself and the protocol's error base (which the errors re-export).
FOUNDATION = ("rig.errors", "rig.schema", "rig.tomlschema")
RULES = {
    "rig.protocol": ("rig.protocol",),
    "rig.record": ("rig.record",),
    "rig.plant": ("rig.plant", *FOUNDATION),
    "rig.emulator": ("rig.emulator", "rig.protocol", "rig.plant", *FOUNDATION),
    **{m: (*FOUNDATION, "rig.protocol.errors", "rig.protocol.files") for m in FOUNDATION},
}


def _module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _within(name: str, packages: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in packages)


def _imports(path: pathlib.Path) -> set[str]:
    """Every module of ours this file imports, wherever in the file (deferred imports count)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
        elif isinstance(node, ast.ImportFrom):
            names.add("<relative import>")  # would hide where it goes
    return {n for n in names if n == "<relative import>" or _within(n, ("rig",))}


def _files(package: str) -> list[pathlib.Path]:
    folder = SRC.joinpath(*package.split(".")[1:])
    return sorted(folder.rglob("*.py")) if folder.is_dir() else [folder.with_suffix(".py")]


@pytest.mark.parametrize("package", sorted(RULES))
def test_a_room_imports_only_what_its_rule_allows(package):
    files = _files(package)
    assert files, package
    bad = {_module_name(f): sorted(n for n in _imports(f) if not _within(n, RULES[package]))
           for f in files}
    assert {k: v for k, v in bad.items() if v} == {}


def test_nothing_below_the_commands_imports_a_command():
    below = [f for f in SRC.rglob("*.py") if not _within(_module_name(f), COMMANDS)]
    assert len(below) > 20
    bad = {_module_name(f): sorted(n for n in _imports(f) if _within(n, COMMANDS))
           for f in below}
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_rule_checker_sees_a_forbidden_import(tmp_path):
    """The checker itself: a deferred import of the driver inside a function is found."""
    f = tmp_path / "x.py"
    f.write_text("def f():\n    from rig.host.client import ConditionerClient\n    import numpy\n")
    assert _imports(f) == {"rig.host.client"}
