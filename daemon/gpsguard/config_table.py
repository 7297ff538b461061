"""Reading one TOML table of the config: typed getters that name the key, then unknown keys.

Every getter raises ``ConfigError`` with the file and the dotted key (``can.speed.unit``), so
``config.py`` only says what each key is; ``Table.done()`` rejects keys nobody asked for.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from gpsguard.artifacts import bundled_path
from gpsguard.errors import ConfigError

_REQUIRED = object()


class Table:
    """One TOML table being read: typed getters, then ``done()`` rejects unknown keys."""

    def __init__(self, data: dict[str, Any], prefix: str, file: Path) -> None:
        self.data = data
        self.prefix = prefix
        self.file = file
        self.seen: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, reason: str) -> ConfigError:
        return ConfigError(self.file, self.key(name), reason)

    def raw(self, name: str, default: Any) -> Any:
        self.seen.add(name)
        if name in self.data:
            return self.data[name]
        if default is _REQUIRED:
            raise self.error(name, "required key is missing")
        return default

    def table(self, name: str) -> Table:
        value = self.raw(name, {})
        if not isinstance(value, dict):
            raise self.error(name, f"must be a table ([{self.key(name)}]), got {_describe(value)}")
        return Table(value, self.key(name), self.file)

    def string(self, name: str, default: Any = _REQUIRED, allow_empty: bool = False) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {_describe(value)}")
        if not value and not allow_empty:
            raise self.error(name, "must not be empty")
        if any(ord(ch) < 0x20 or ord(ch) == 0x7F for ch in value):
            # no name, path or device has one; a NUL would only fail later, deep in the runtime
            raise self.error(name, f"must not contain control characters, got {value!r}")
        return value

    def choice(self, name: str, choices: tuple[str, ...], default: Any = _REQUIRED,
               fold_case: bool = False) -> str:
        """One of ``choices``; with ``fold_case``, in any case (``"INFO"`` is ``"info"``)."""
        value = self.string(name, default, allow_empty=True)
        if fold_case:
            value = value.lower()
        if value not in choices:
            raise self.error(name, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def integer(self, name: str, default: Any, lo: int, hi: int) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer, got {_describe(value)}")
        if not lo <= value <= hi:
            raise self.error(name, f"must be between {lo} and {hi}, got {value}")
        return value

    def number(self, name: str, default: Any, lo: float, hi: float) -> float:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(name, f"must be a number, got {_describe(value)}")
        if not (math.isfinite(value) and lo <= value <= hi):
            raise self.error(name, f"must be between {lo:g} and {hi:g}, got {value!r}")
        return float(value)

    def path(self, name: str, default: Any, bundled: str | None = None) -> Path:
        """A path relative to the config's folder; ``""`` means the bundled file ``bundled``."""
        value = self.string(name, default, allow_empty=bundled is not None)
        if not value and bundled is not None:
            return bundled_path(bundled)
        return Path(os.path.abspath(self.file.parent / value))

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.seen)
        if unknown:
            known = ", ".join(sorted(self.seen)) or "none"
            raise self.error(unknown[0], f"unknown key (known keys here: {known})")


def _describe(value: Any) -> str:
    kind = {dict: "table", list: "array", str: "string", bool: "boolean", int: "integer",
            float: "float"}.get(type(value), type(value).__name__)
    return f"{value!r} ({kind})" if kind != "table" else "a table"
