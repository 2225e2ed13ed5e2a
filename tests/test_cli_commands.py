"""The `rig` command is a list of command modules: each registers its own subparser, and
registering them all loads none of the heavy optional libraries."""

from __future__ import annotations

import argparse
import subprocess
import sys

from rig.cli import build_parser


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_command_is_handled_in_its_own_module():
    handlers = {name: p.get_default("func") for name, p in _commands().items()}
    assert len(handlers) >= 16 and all(callable(f) for f in handlers.values()), handlers
    assert {n: f.__module__ for n, f in handlers.items() if f.__module__ == "rig.cli"} == {}
    assert handlers["run"].__module__ == "rig.commands.run"
    assert handlers["emulate"].__module__ == "rig.emulator.cli"
    assert handlers["goto"] is handlers["center"]  # one handler, two commands


def test_registering_every_command_imports_no_heavy_extra():
    code = ("import sys\nfrom rig.cli import main\n"
            "try:\n    main(['run', '--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('optuna', 'scipy', 'matplotlib', 'control') "
            "if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True).stdout
    assert "usage: rig run" in out
    assert out.strip().splitlines()[-1] == "[]", out[-300:]
