"""The paper's published values (src/rig/data/paper_results.toml) and lookups into them.

The study's tables name the paper cells they show by path, e.g. ("table2", "absmc", "M_e"); a
path that leads nowhere is a transcription gap and raises, so no table silently shows a blank.
"""

from __future__ import annotations

from importlib import resources
from typing import Any

from rig.errors import ConfigError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

NOT_TABULATED = "not tabulated"
SOURCE = "rig/data/paper_results.toml"


def load_paper_results() -> dict[str, Any]:
    """The transcribed results as a dict; a broken file is a one-line ConfigError."""
    text = resources.files("rig").joinpath("data", "paper_results.toml").read_text("utf-8")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{SOURCE}: invalid TOML ({exc})") from None


def paper_value(paper: dict[str, Any], path: tuple[str, ...] | None) -> float | str:
    """The number at `path`; None stands for a cell the paper does not give (NOT_TABULATED)."""
    if path is None:
        return NOT_TABULATED
    node: Any = paper
    for part in path:
        if not isinstance(node, dict) or part not in node:
            raise ConfigError(f"{SOURCE}: {'.'.join(path)}: missing")
        node = node[part]
    if isinstance(node, bool) or not isinstance(node, (int, float)):
        raise ConfigError(f"{SOURCE}: {'.'.join(path)}: expected a number, got {node!r}")
    return float(node)
