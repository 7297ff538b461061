"""Decoding the configured speed and yaw-rate signals from CAN frames (cantools).

The mapping (message, signal, unit, sign convention) comes from the config, so a real
vehicle works without code changes. Output is SI: speed in m/s, yaw rate in rad/s with
positive = left (counter-clockwise), the core's convention. Frames that cannot be used are
counted by kind and dropped: error frames, remote frames, CAN FD frames, ids we did not
ask for (an extended frame is never a standard one with the same number), wrong length,
undecodable payloads, values outside the signal's range.

The range of a signal is the DBC's ``[minimum|maximum]`` when that is a range the signal can
carry (opendbc writes placeholders such as ``[0|65535]`` for a 10-bit signed quantity; those
are ignored), narrowed to what a road vehicle can do (``MAX_SPEED_MPS``, ``MAX_YAW_RATE_RPS``),
so the all-ones "signal invalid" raw value of a 16-bit speed never reaches the detector.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import can

SPEED_UNITS = {"km/h": 1.0 / 3.6, "m/s": 1.0, "mph": 0.44704}
YAW_UNITS = {"deg/s": math.pi / 180.0, "rad/s": 1.0}
MAX_SPEED_MPS = 150.0
"""540 km/h: faster than any road vehicle; a larger speed is a broken or "invalid" signal."""
MAX_YAW_RATE_RPS = math.pi
"""180 deg/s: a car turns at most about 1 rad/s, even at full lock; beyond this is no yaw rate."""
BAD_KINDS = ("error_frame", "remote_frame", "fd_frame", "unknown_id", "wrong_dlc", "undecodable",
             "out_of_range")
"""Every kind of dropped frame, as the keys of ``CanDecoder.bad``."""


@dataclass(frozen=True)
class SignalSpec:
    """Where one input lives in the DBC and how to turn it into SI."""

    message: str
    signal: str
    unit: str
    positive: str = "left"
    """Yaw rate only: which turn direction the raw signal calls positive."""


@dataclass(frozen=True)
class Sample:
    kind: str
    """"speed" (m/s) or "yaw_rate" (rad/s, positive left)."""
    value: float


class CanDecoder:
    """Frame → samples of the configured signals, counting what it drops."""

    def __init__(self, db: Any, speed: SignalSpec, yaw_rate: SignalSpec) -> None:
        self.db = db
        self.bad: Counter[str] = Counter()
        self.examples: dict[str, str] = {}
        """The first dropped frame of each kind, so the caller can log each kind once."""
        self._routes: dict[int, list[_Route]] = {}
        self._messages: dict[int, Any] = {}
        for kind, spec in (("speed", speed), ("yaw_rate", yaw_rate)):
            message = db.get_message_by_name(spec.message)
            unit = SPEED_UNITS[spec.unit] if kind == "speed" else YAW_UNITS[spec.unit]
            factor = unit if kind == "speed" or spec.positive == "left" else -unit
            limit = (MAX_SPEED_MPS if kind == "speed" else MAX_YAW_RATE_RPS) / unit
            lo, hi = _signal_range(message.get_signal_by_name(spec.signal))
            route = _Route(kind, spec.signal, factor, max(lo, -limit), min(hi, limit))
            self._routes.setdefault(message.frame_id, []).append(route)
            self._messages[message.frame_id] = message

    @property
    def frame_ids(self) -> list[int]:
        return sorted(self._routes)

    def filters(self) -> list[dict[str, Any]]:
        """python-can receive filters for exactly the configured ids."""
        out = []
        for frame_id in self.frame_ids:
            extended = bool(self._messages[frame_id].is_extended_frame)
            out.append({"can_id": frame_id, "can_mask": 0x1FFFFFFF if extended else 0x7FF,
                        "extended": extended})
        return out

    def decode(self, msg: can.Message) -> list[Sample]:
        if msg.is_error_frame:
            return self._drop("error_frame", msg)
        if msg.is_remote_frame:
            return self._drop("remote_frame", msg)
        if msg.is_fd:
            return self._drop("fd_frame", msg)
        routes = self._routes.get(msg.arbitration_id)
        if routes is None:
            return self._drop("unknown_id", msg)
        message = self._messages[msg.arbitration_id]
        if bool(msg.is_extended_id) != bool(message.is_extended_frame):
            return self._drop("unknown_id", msg)  # another frame that happens to have our id's number
        if msg.dlc != message.length:
            return self._drop("wrong_dlc", msg)
        try:
            values = message.decode(bytes(msg.data), decode_choices=False, scaling=True)
        except Exception:  # cantools raises several types for bad payloads
            return self._drop("undecodable", msg)
        out = []
        for route in routes:
            raw = values.get(route.signal)
            if not isinstance(raw, int | float) or not route.lo <= raw <= route.hi:  # NaN fails too
                self._drop("out_of_range", msg)
                continue
            out.append(Sample(route.kind, float(raw) * route.factor))
        return out

    def _drop(self, kind: str, msg: can.Message) -> list[Sample]:
        self.bad[kind] += 1
        if kind not in self.examples:
            self.examples[kind] = str(msg)
        return []

    @property
    def bad_total(self) -> int:
        return sum(self.bad.values())


@dataclass(frozen=True)
class _Route:
    """One configured signal of a message: its kind, SI factor and accepted physical range."""

    kind: str
    signal: str
    factor: float
    lo: float
    hi: float


def _signal_range(signal: Any) -> tuple[float, float]:
    """The DBC's [minimum|maximum] of ``signal`` if the signal can carry it, else no limit."""
    lo, hi = signal.minimum, signal.maximum
    if lo is None or hi is None or not lo < hi or signal.is_float:
        return -math.inf, math.inf
    top = 2 ** (signal.length - 1) if signal.is_signed else 2 ** signal.length
    raw_lo, raw_hi = (-top, top - 1) if signal.is_signed else (0, top - 1)
    ends = sorted((raw_lo * signal.scale + signal.offset, raw_hi * signal.scale + signal.offset))
    if ends[0] - 1e-9 <= lo and hi <= ends[1] + 1e-9:
        return float(lo), float(hi)
    return -math.inf, math.inf  # a placeholder wider than the signal: not a statement of range
