"""The shipped experiments, and what `rig run EXPERIMENT` means by its argument.

The paper's references ship inside the package (hil/experiments is the same folder in a clone),
so `rig run` with no argument is exactly `hil/experiments/sine.toml`, and a bare name such as
`rig run step` finds the shipped experiment from any working directory.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from rig.errors import ConfigError

DEFAULT = "sine"


def shipped_folder() -> Path:
    """The folder of the shipped experiments (package data)."""
    return Path(str(resources.files("rig") / "data" / "experiments"))


def shipped_experiments() -> list[str]:
    """The names of the shipped experiments, sorted."""
    return sorted(p.stem for p in shipped_folder().glob("*.toml"))


def resolve_experiment(argument: str | None) -> Path:
    """The experiment file an argument names: a path, a shipped name, or the default sine.

    A path that exists wins; a bare name (no folder, no suffix) that is not a file here is
    looked up among the shipped experiments; anything else is a one-line error listing them.
    """
    if argument is None:
        return shipped_folder() / f"{DEFAULT}.toml"
    path = Path(argument)
    if path.exists():
        return path
    bare = path.name == argument and path.suffix == ""
    if bare and argument in shipped_experiments():
        return shipped_folder() / f"{argument}.toml"
    names = ", ".join(shipped_experiments())
    hint = "not a shipped experiment either" if bare else "no such file"
    raise ConfigError(f"{argument}: {hint} (shipped experiments, by name or as "
                      f"hil/experiments/NAME.toml: {names})")
