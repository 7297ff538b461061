"""What one fault-log record is made of: a safe JSON line, event ids, UTC times, and the
identities of the files that decoded it (schema in docs/fault-log.md)."""

from __future__ import annotations

import hashlib
import json
import math
import numbers
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # a type only: reading a fault log needs no config module
    from gpsguard.config import CanConfig


def encode_record(record: dict[str, Any]) -> bytes:
    """One JSON line: sorted keys, ASCII only, NaN/inf as null, newline-terminated.

    JSON escapes quotes, newlines and control characters inside strings, so no value
    can end a line early or forge another record.
    """
    text = json.dumps(_json_safe(record), sort_keys=True, ensure_ascii=True, allow_nan=False)
    return text.encode("ascii") + b"\n"


def _json_safe(value: Any) -> Any:
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        number = float(value)
        return number if math.isfinite(number) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"fault record value {value!r} ({type(value).__name__}) is not JSON data")


def new_event_id(t_wall: float) -> str:
    """``20261213T221503Z-4120``: the UTC second of ``t_wall`` (epoch seconds), then its
    fraction in units of 100 µs. Sorts by time, and is unique because two onsets are at
    least one GPS epoch (≥ 50 ms) apart."""
    ticks = math.floor(t_wall * 10_000)
    second, fraction = divmod(ticks, 10_000)
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(second)) + f"-{fraction:04d}"


def utc_iso(t_wall: float) -> str:
    """ISO 8601 UTC with milliseconds, e.g. ``2026-12-13T22:15:03.412Z``."""
    ms = int(round(t_wall * 1000.0))
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(ms // 1000)) + f".{ms % 1000:03d}Z"


def file_identity(path: str | Path) -> dict[str, str]:
    """``{"path", "sha256"}`` of a file, for the record's ``calibration`` and ``can.dbc``."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 16), b""):
            digest.update(block)
    return {"path": str(path), "sha256": digest.hexdigest()}


def can_mapping(can_config: CanConfig) -> dict[str, Any]:
    """The record's ``can`` field: DBC identity and signal mapping, enough to decode a freeze frame."""
    speed, yaw = can_config.speed, can_config.yaw_rate
    return {"dbc": file_identity(can_config.dbc),
            "speed": {"message": speed.message, "signal": speed.signal, "unit": speed.unit},
            "yaw_rate": {"message": yaw.message, "signal": yaw.signal, "unit": yaw.unit,
                         "positive": yaw.positive}}
