"""The emulator meets the host only in the DBC: it must never import the host's modules."""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

import rig.emulator

# rig.schema, rig.tomlschema and rig.errors are the shared, host-free readers every file's
# values go through (types, units, ranges); they import nothing else of rig.
ALLOWED = ("rig.protocol", "rig.plant", "rig.emulator", "rig.schema", "rig.tomlschema",
           "rig.errors")
FORBIDDEN = ("rig.host.client", "rig.host.scheduler", "rig.control", "rig.host.bus", "rig.cli")


def _rig_imports(path: pathlib.Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.ImportFrom):
            names.add("relative import")  # would hide where it goes: not allowed either
    return {n for n in names if n == "rig" or n.startswith("rig.") or n == "relative import"}


def test_the_emulators_files_import_only_protocol_and_plant():
    folder = pathlib.Path(rig.emulator.__file__).parent
    files = sorted(folder.glob("*.py"))
    assert len(files) >= 4
    bad = {f.name: sorted(n for n in _rig_imports(f) if not n.startswith(ALLOWED))
           for f in files}
    assert {k: v for k, v in bad.items() if v} == {}


def test_importing_the_emulator_loads_no_host_module():
    code = ("import sys, rig.emulator; "
            "print('\\n'.join(m for m in sys.modules if m.startswith('rig')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60).stdout.split()
    assert "rig.emulator" in out and "rig.plant" in out and "rig.protocol" in out
    assert [m for m in out if m.startswith(FORBIDDEN)] == []
