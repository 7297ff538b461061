"""The streaming monitor: one ``update`` per 0.1 s epoch, a Verdict when a GPS fix arrives.

This is the single implementation of the detection pipeline. The daemon, the demo, the
replay bench and ``gpsguard evaluate`` all feed it the same way: every epoch the motion
from the CAN front end, the predictor's body-frame window displacements for it, and the
GPS fix for the epoch's end time if there is one. Between fixes (a 1 Hz receiver, a
dropped sentence) the predicted displacement is the sum over the consecutive windows
since the last fix. After a gap longer than ``max_gap_s`` there is nothing to compare
with: the next fix only re-anchors, and on the move the heading is learnt anew.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.detector import AttackType, Decision, Detector, Errors
from gpsguard.core.motion import EpochMotion
from gpsguard.core.reference import OdometryReference


@dataclass(frozen=True)
class GpsFix:
    """A valid GPS position at the epoch's end, in the monitor's local east/north frame."""

    t_s: float
    east_m: float
    north_m: float
    speed_mps: float | None = None
    """Speed over ground reported by the receiver; None → derived from the fixes."""


@dataclass(frozen=True)
class Verdict:
    """The monitor's judgement of one GPS fix against the vehicle's own motion."""

    t_s: float
    attack: AttackType
    score: float
    displacement_error_m: float
    speed_error_mps: float
    epsilon_m: float
    deviation_m: float
    static: bool
    gps_speed_mps: float
    sensor_speed_mps: float
    gps_en: tuple[float, float]
    predicted_en: tuple[float, float]
    heading_known: bool

    @property
    def anomalous(self) -> bool:
        return self.attack is not AttackType.NONE


@dataclass(frozen=True)
class MonitorConfig:
    max_gap_s: float = 2.0
    """Longest interval between two fixes that is still compared."""
    trust_score: float = 0.5
    """A clean epoch teaches the heading/scale references only when its score is below this."""


class Monitor:
    """Detector + odometry reference, driven epoch by epoch. All state lives here."""

    def __init__(self, detector: Detector, reference: OdometryReference | None = None,
                 config: MonitorConfig | None = None) -> None:
        self.detector = detector
        self.reference = reference or OdometryReference()
        self.config = config or MonitorConfig()
        self._last_fix: GpsFix | None = None
        self._pending_en = [0.0, 0.0]
        self._pending_distance_m = 0.0
        self._pending_s = 0.0
        self._pending_speed_sum = 0.0

    def update(self, motion: EpochMotion, body_disp_m: NDArray[np.float64],
               fix: GpsFix | None) -> Verdict | None:
        """Advance one epoch; returns a Verdict when ``fix`` could be compared."""
        pred = self.reference.predict_en(motion.window_heading_rad, body_disp_m)
        self.reference.advance(motion.heading_change_rad, motion.duration_s, motion.stationary)
        self._pending_en[0] += pred[0]
        self._pending_en[1] += pred[1]
        self._pending_distance_m += float(np.sum(np.hypot(body_disp_m[:, 0], body_disp_m[:, 1])))
        self._pending_s += motion.duration_s
        self._pending_speed_sum += motion.speed_mps * motion.duration_s
        if fix is None:
            if self._pending_s > self.config.max_gap_s:
                self._lose_gps(motion)
            return None
        verdict = self._judge(fix) if self._last_fix is not None else None
        self._last_fix = fix
        self._reset_pending()
        return verdict

    def sensors_lost(self) -> None:
        """The CAN signals went stale: nothing since the last fix can be predicted."""
        self._last_fix = None
        self.reference.forget_heading()
        self._reset_pending()

    def _judge(self, fix: GpsFix) -> Verdict:
        assert self._last_fix is not None
        dt = self._pending_s
        gps = (fix.east_m - self._last_fix.east_m, fix.north_m - self._last_fix.north_m)
        pred = (self._pending_en[0], self._pending_en[1])
        gps_speed = fix.speed_mps if fix.speed_mps is not None else math.hypot(*gps) / dt
        sensor_speed = self.reference.scale * self._pending_speed_sum / dt
        if self.reference.heading_known:
            disp_err = math.hypot(gps[0] - pred[0], gps[1] - pred[1])
        else:
            # no absolute heading yet: only the lengths can be compared
            disp_err = abs(math.hypot(*gps) - self.reference.scale * self._pending_distance_m)
        errors = Errors(disp_err, abs(gps_speed - sensor_speed), gps_speed, sensor_speed,
                        gps, pred)
        decision = self.detector.decide(errors)
        if not decision.anomalous and decision.score < self.config.trust_score:
            self.reference.learn(gps, pred, dt)
        return _verdict(fix.t_s, decision, errors, self.reference.heading_known)

    def _lose_gps(self, motion: EpochMotion) -> None:
        self._last_fix = None
        if not motion.stationary:
            self.reference.forget_heading()
        self._reset_pending()

    def _reset_pending(self) -> None:
        self._pending_en = [0.0, 0.0]
        self._pending_distance_m = 0.0
        self._pending_s = 0.0
        self._pending_speed_sum = 0.0


def _verdict(t_s: float, d: Decision, e: Errors, heading_known: bool) -> Verdict:
    return Verdict(t_s=t_s, attack=d.attack, score=d.score,
                   displacement_error_m=e.displacement_m, speed_error_mps=e.speed_mps,
                   epsilon_m=d.epsilon_m, deviation_m=d.deviation_m, static=d.static,
                   gps_speed_mps=e.gps_speed_mps, sensor_speed_mps=e.sensor_speed_mps,
                   gps_en=e.gps_en, predicted_en=e.predicted_en, heading_known=heading_known)
