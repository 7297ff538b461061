"""Scoring a bench run: a candump capture of our frames against the replayer's labels.

    gpsguard score CANDUMP.log LABELS.json [--json]

The capture must hold GPSGUARD_ALERT / GPSGUARD_STATUS and the replayer's GPSGUARD_SPEED
frames (``candump -L vcan0,5A0:7FF,5A1:7FF,5B0:7FF``); the speed frames put the drive's
time on the capture's clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from gpsguard.core.detector import AttackType
from gpsguard.frames import CounterChecker, FrameCodec

EPOCH_S = 0.1
NAMES = {"turn-by-turn": AttackType.TURN_BY_TURN, "stop": AttackType.STOP,
         "overshoot": AttackType.OVERSHOOT, "small-bias": AttackType.SMALL_BIAS,
         "small-bias-scaled": AttackType.SMALL_BIAS}


@dataclass
class Capture:
    frames: list[tuple[float, int, bytes]]

    @classmethod
    def read(cls, *paths: Path) -> Capture:
        frames = []
        for path in paths:
            for line in path.read_text().splitlines():
                stamp, _, frame = line.split(" ", 2)
                ident, _, data = frame.split()[0].partition("#")
                frames.append((float(stamp.strip("()")), int(ident, 16), bytes.fromhex(data)))
        frames.sort()
        return cls(frames)

    def decoded(self, frame_id: int, codec: FrameCodec) -> list[tuple[float, dict[str, Any]]]:
        return [(t, codec.decode(can.Message(arbitration_id=i, data=d, is_extended_id=False)))
                for t, i, d in self.frames if i == frame_id]


@dataclass
class Score:
    status_frames: int
    status_median_period_s: float | None
    status_crc_failures: int
    status_counter_lost: int
    alert_frames: int
    alert_crc_failures: int
    onsets: list[dict[str, Any]] = field(default_factory=list)
    attacks: list[dict[str, Any]] = field(default_factory=list)
    false_alarms: int = 0


def score(capture: Capture, labels: dict[str, Any], codec: FrameCodec | None = None) -> Score:
    codec = codec or FrameCodec()
    status = capture.decoded(codec.status_id, codec)
    alerts = capture.decoded(codec.alert_id, codec)
    checker = CounterChecker()
    for _, s in status:
        checker.check(int(s["COUNTER"]))
    times = np.array([t for t, _ in status])
    offset = _drive_to_capture(capture, labels)
    onsets = _onsets(alerts)
    result = Score(len(status), float(np.median(np.diff(times))) if times.size > 2 else None,
                   sum(not s["crc_ok"] for _, s in status), checker.lost_total, len(alerts),
                   sum(not s["crc_ok"] for _, s in alerts),
                   [{"t_rel_s": t - offset - labels["t0_unix_s"],
                     "type": AttackType(k).label} for t, k in onsets])
    matched: set[int] = set()
    for attack in labels["attacks"]:
        first = next((e["t_rel_s"] for e in labels["epochs"] if e["attacked"]
                      and e["t_rel_s"] >= attack["onset_rel_s"]), None)
        hit = next((i for i, o in enumerate(result.onsets)
                    if attack["onset_rel_s"] <= o["t_rel_s"] <= attack["end_rel_s"] + 2.0), None)
        entry = {"kind": attack["kind"], "onset_rel_s": attack["onset_rel_s"],
                 "first_attacked_rel_s": first, "detected_rel_s": None, "epochs_late": None,
                 "type_correct": False}
        if hit is not None:
            matched.add(hit)
            o = result.onsets[hit]
            entry.update(detected_rel_s=o["t_rel_s"], type_correct=o["type"] ==
                         NAMES[attack["kind"]].label,
                         epochs_late=None if first is None else (o["t_rel_s"] - first) / EPOCH_S)
        result.attacks.append(entry)
    result.false_alarms = len(result.onsets) - len(matched)
    return result


def _drive_to_capture(capture: Capture, labels: dict[str, Any]) -> float:
    first_speed = next((t for t, i, _ in capture.frames if i == 0x5B0), None)
    if first_speed is None:
        raise ValueError("the capture has no GPSGUARD_SPEED (0x5B0) frame to align the drive on")
    return first_speed - float(labels["first_speed_frame_unix_s"])


def _onsets(alerts: list[tuple[float, dict[str, Any]]]) -> list[tuple[float, int]]:
    out, active = [], False
    for t, s in alerts:
        if s["ACTIVE"] and not active:
            out.append((t, int(s["ATTACK_TYPE"])))
        active = bool(s["ACTIVE"])
    return out
