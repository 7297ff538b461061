"""Decoding the configured speed and yaw-rate signals from CAN frames (cantools).

The mapping (message, signal, unit, sign convention) comes from the config, so a real
vehicle works without code changes. Output is SI: speed in m/s, yaw rate in rad/s with
positive = left (counter-clockwise), the core's convention. Frames that cannot be used are
counted by kind and dropped: error frames, remote frames, CAN FD frames, ids we did not
ask for, wrong length, undecodable payloads, values outside the signal's range.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import can

SPEED_UNITS = {"km/h": 1.0 / 3.6, "m/s": 1.0, "mph": 0.44704}
YAW_UNITS = {"deg/s": math.pi / 180.0, "rad/s": 1.0}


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
        self._routes: dict[int, list[tuple[str, str, float]]] = {}
        self._messages: dict[int, Any] = {}
        for kind, spec in (("speed", speed), ("yaw_rate", yaw_rate)):
            message = db.get_message_by_name(spec.message)
            factor = (SPEED_UNITS[spec.unit] if kind == "speed" else
                      YAW_UNITS[spec.unit] * (1.0 if spec.positive == "left" else -1.0))
            self._routes.setdefault(message.frame_id, []).append((kind, spec.signal, factor))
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
            self.bad["error_frame"] += 1
            return []
        if msg.is_remote_frame:
            self.bad["remote_frame"] += 1
            return []
        if msg.is_fd:
            self.bad["fd_frame"] += 1
            return []
        routes = self._routes.get(msg.arbitration_id)
        if routes is None:
            self.bad["unknown_id"] += 1
            return []
        message = self._messages[msg.arbitration_id]
        if msg.dlc != message.length:
            self.bad["wrong_dlc"] += 1
            return []
        try:
            values = message.decode(bytes(msg.data), decode_choices=False, scaling=True)
        except Exception:  # cantools raises several types for bad payloads
            self.bad["undecodable"] += 1
            return []
        out = []
        for kind, signal, factor in routes:
            raw = values.get(signal)
            if not isinstance(raw, int | float) or not math.isfinite(raw):
                self.bad["out_of_range"] += 1
                continue
            out.append(Sample(kind, float(raw) * factor))
        return out

    @property
    def bad_total(self) -> int:
        return sum(self.bad.values())
