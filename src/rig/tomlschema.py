"""Small, strict readers for the project's TOML tables.

Operators edit the rig profiles and experiments by hand; a misspelt key must not be silently
ignored (a misspelt `position_max_m` would mean a limit that is not there). Every reader here
refuses unknown keys and wrong types with one line naming the file and the dotted key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rig.errors import ConfigError
from rig.protocol.files import NotARegularFile, read_regular
from rig.schema import REQUIRED, Field

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

_MISSING = REQUIRED


def file_relative(base: Path | None, value: str) -> Path:
    """A path named in the file `base`: from that file's folder, made absolute (as written when
    it is absolute or there is no file). Every path a profile or an experiment names is read
    so, so that the file means the same from any working folder and a run's config.json, which
    records the resolved profile, says where each file was."""
    p = Path(value).expanduser()
    return p if p.is_absolute() or base is None else (base.parent / p).absolute()


# A configuration file is a few kB; anything far larger is not one (and tomllib would hold it all).
MAX_TOML_BYTES = 4 * 1024 * 1024


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; missing, unreadable, special (FIFO, device) or malformed files are a
    one-line ConfigError."""
    p = Path(path)
    try:
        data = read_regular(p, MAX_TOML_BYTES)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected a TOML file") from None
    except NotARegularFile as exc:  # a FIFO would block the command for good; a device
        raise ConfigError(f"{p}: {exc}, expected a TOML file") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{p}: cannot read: {' '.join(str(exc).split())[:200]}") from None
    if len(data) > MAX_TOML_BYTES:
        raise ConfigError(f"{p}: larger than {MAX_TOML_BYTES // 1024} kB: not a TOML file")
    return parse_toml(data, str(p))


def parse_toml(data: bytes | str, source: str) -> dict[str, Any]:
    """Parse TOML text or bytes; invalid UTF-8, bad syntax or absurd nesting are one line."""
    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{source}: not UTF-8 text (byte {exc.start}): not a TOML file") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: malformed TOML: {' '.join(str(exc).split())}") from None
    except RecursionError:
        raise ConfigError(f"{source}: malformed TOML: nested too deeply") from None


class Table:
    """A view of one TOML table that remembers where it came from and which keys were read."""

    def __init__(self, data: Any, source: str, prefix: str = "") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}: {prefix or 'top level'}: expected a table")
        self.data = data
        self.source = source
        self.prefix = prefix
        self._seen: set[str] = set()

    def where(self, key: str) -> str:
        return f"{self.source}: {self.prefix}{'.' if self.prefix else ''}{key}"

    def error(self, key: str, reason: str) -> ConfigError:
        return ConfigError(f"{self.where(key)}: {reason}")

    def has(self, key: str) -> bool:
        return key in self.data

    def _get(self, key: str, default: Any) -> Any:
        self._seen.add(key)
        if key not in self.data:
            if default is _MISSING:
                raise self.error(key, "missing")
            return default
        return self.data[key]

    def _in_range(self, key: str, value: Any, minimum: Any, maximum: Any) -> Any:
        """value if it lies within the bounds given (None: unbounded), else the error that
        names the bound it crosses."""
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be >= {minimum}, got {value!r}")
        if maximum is not None and value > maximum:
            raise self.error(key, f"must be <= {maximum}, got {value!r}")
        return value

    def str(self, key: str, default: Any = _MISSING, choices: tuple[str, ...] = ()) -> Any:
        value = self._get(key, default)
        if value is default and key not in self.data:
            return value
        if not isinstance(value, str):
            raise self.error(key, f"expected a string, got {value!r}")
        if choices and value not in choices:
            raise self.error(key, f"{value!r} is not one of {', '.join(choices)}")
        return value

    def float(
        self,
        key: str,
        default: Any = _MISSING,
        minimum: float | None = None,
        maximum: float | None = None,
        positive: bool = False,
    ) -> Any:
        value = self._get(key, default)
        if value is default and key not in self.data:
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {value!r}")
        if positive and value <= 0:
            raise self.error(key, f"must be > 0, got {value!r}")
        return self._in_range(key, value, minimum, maximum)

    def int(
        self, key: str, default: Any = _MISSING, minimum: int | None = None,
        maximum: int | None = None,
    ) -> Any:
        value = self._get(key, default)
        if value is default and key not in self.data:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected an integer, got {value!r}")
        return self._in_range(key, value, minimum, maximum)

    def bool(self, key: str, default: Any = _MISSING) -> Any:
        value = self._get(key, default)
        if value is default and key not in self.data:
            return value
        if not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {value!r}")
        return value

    def field(self, f: Field) -> Any:
        """The value of `f` checked against its schema (type, finiteness, range), or its
        default when absent (a required field that is absent is an error)."""
        value = self._get(f.key, f.default)
        if f.key not in self.data:
            return value
        return f.check(value, self.where(f.key))

    def fields(self, fields: dict[str, Field]) -> dict[str, Any]:
        """Every field of a section read and checked (a required one absent is an error)."""
        return {k: self.field(f) for k, f in fields.items()}

    def table(self, key: str, required: bool = False) -> Table | None:
        if key not in self.data:
            self._seen.add(key)
            if required:
                raise self.error(key, "missing table")
            return None
        value = self._get(key, _MISSING)
        return Table(value, self.source, f"{self.prefix}.{key}" if self.prefix else key)

    def raw(self, key: str, default: Any = None) -> Any:
        """A value handed unparsed to another module's reader (it does its own checks)."""
        return self._get(key, default)

    def done(self) -> None:
        """Refuse every key that no reader asked for."""
        unknown = sorted(set(self.data) - self._seen)
        if unknown:
            raise self.error(unknown[0], "unknown key")
