"""The streaming monitor: one ``update`` per 0.1 s epoch, a Verdict when a GPS fix arrives.

This is the single implementation of the detection pipeline. The daemon, the demo, the
replay bench and ``gpsguard evaluate`` all feed it the same way: every epoch the motion
from the CAN front end, the predictor's body-frame window displacements for it, and the
GPS fix for the epoch's end time if there is one. Between fixes (a 1 Hz receiver, a
dropped sentence) the predicted displacement is the sum over the consecutive windows
since the last fix. After a gap longer than ``max_gap_s`` there is nothing to compare
with: the next fix only re-anchors, and on the move the heading is learnt anew.

With ``MonitorConfig.consistency`` set (gpsguard's default) the monitor also runs the
multi-horizon consistency check (``core.consistency``) and *latches* the alarm: once the
per-epoch checks or the consistency check fire, the alarm stays until the GPS agrees with
the track dead-reckoned from the last trusted fix for ``agree_s`` seconds. The Verdict
keeps the per-epoch judgement (``attack``, the paper's sense) apart from the alarm
(``alarm``: per-epoch or latched), and says why a latch cleared.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.alarm import (
    AlarmMachine,
    AlarmPolicy,
    AlarmStep,
    Evidence,
    TrackAgreement,
)
from gpsguard.core.consistency import (
    SLOW_REFERENCE,
    ConsistencyCalibration,
    ConsistencyCheck,
    ConsistencyConfig,
    ConsistencyResult,
)
from gpsguard.core.detector import JUMP_SCORE, AttackType, Calibration, Decision, Detector, Errors
from gpsguard.core.motion import EpochMotion
from gpsguard.core.reference import OdometryReference, ReferenceConfig
from gpsguard.core.standstill import Standstill
from gpsguard.core.steps import step_tolerance_m
from gpsguard.core.verdict import GpsFix, Verdict


@dataclass(frozen=True)
class MonitorConfig:
    max_gap_s: float = 2.0
    """Longest interval between two fixes that is still compared."""
    trust_score: float = 0.5
    """A clean epoch teaches the heading/scale references only when its score is below this."""
    hold_clear_epochs: int = 0
    """Alarm hold: once flagged, stay flagged (with the onset's type) until this many
    consecutive epochs score below ``clear_score``. 0 = no hold, the paper's behaviour."""
    clear_score: float = 0.5
    standstill_settle_epochs: int = 5
    """Fixes averaged into the standstill anchor once the speedometer reads 0."""
    standstill_motion_window_s: float = 0.5
    """Standstill motion check: the mean of the newest ``standstill_motion_fixes`` fixes
    against the mean of as many fixes this much earlier (needs a fix every 0.1 s)."""
    standstill_motion_fixes: int = 3
    crawl_mps: float = 2.0
    """Below this speed (and under half the displacement threshold per epoch) a calm epoch
    does not count towards clearing the hold: it could not show the disagreement. Bounded
    so that with coarse thresholds (metres, a consumer receiver) a hold still clears."""
    consistency: ConsistencyConfig | None = None
    """Multi-horizon consistency and alarm latching; None = off (per-epoch checks only)."""
    confirm_score: float = 0.0
    """With consistency on: a first per-epoch anomaly scoring below this raises the alarm
    only once a second epoch is flagged within the alarm hold (``hold_clear_epochs``). GPS
    noise at the edge of a threshold flags one epoch alone; an attack goes on. 0 = every
    anomaly alarms at once. Not used with the multipath step hold, which confirms every
    step its own way."""


PAPER = MonitorConfig()
"""The method as published: every epoch judged on its own."""
GPSGUARD_EPOCH = MonitorConfig(hold_clear_epochs=3)
"""The per-epoch checks plus a 0.3 s alarm hold (no flicker while the vehicle slows down
under attack, and the GPS must agree again before the alarm clears); no consistency."""
CONFIRM_SCORE = 1.5
"""gpsguard's ``confirm_score``: half as far again past the threshold as the threshold
itself is from the clean mean; docs/detector.md, "Marginal onsets"."""
GPSGUARD_LATCHED = MonitorConfig(hold_clear_epochs=3, consistency=ConsistencyConfig(),
                                 confirm_score=CONFIRM_SCORE)
"""GPSGUARD_EPOCH plus the multi-horizon consistency check, alarm latching and the
confirmation of marginal onsets."""
GPSGUARD = GPSGUARD_LATCHED
"""gpsguard's default (the daemon, the demo, the ``gpsguard`` row of evaluate)."""


RECOVER_AFTER = 3
"""The monitor's reference starts its heading again after this many courses in a row
rejected to the same side (``ReferenceConfig.recover_after``; only with the filter)."""


def receiver_learning(cal: Calibration) -> dict[str, float]:
    """The ``ReferenceConfig`` fields a calibration sets for its receiver: the summed
    learning's baseline and, for a metre-level receiver, the filter's receiver error."""
    return {"learn_baseline_m": cal.reference_baseline_m,
            "receiver_noise_m": cal.reference_noise_m,
            "receiver_wander_m2_s": cal.reference_wander_m2_s}


class Monitor:
    """Detector + odometry reference + the alarm (``core.alarm``), driven epoch by epoch.
    All state lives here: the monitor computes the errors and the evidence, the alarm's
    state machine decides.

    With consistency on and a calibration that saw position steps jump back on clean drives
    (``Calibration.step_revert_s`` > 0: a consumer receiver's multipath), a per-epoch
    anomaly that arrives as one step, with no alarm up, is *held back* (``core.steps``):
    the verdict stands (``attack``), but the alarm waits until the step jumps back (no
    alarm), the anomalies go on (the alarm), or ``step_revert_s`` passes (the horizons
    judge the offset).
    """

    def __init__(self, detector: Detector, reference: OdometryReference | None = None,
                 config: MonitorConfig | None = None,
                 consistency: ConsistencyCalibration | None = None) -> None:
        self.detector = detector
        receiver: dict[str, Any] = receiver_learning(detector.calibration)
        self.reference = reference or OdometryReference(
            ReferenceConfig(**receiver, recover_after=RECOVER_AFTER))
        self.config = config or MonitorConfig()
        self.consistency: ConsistencyCheck | None = None
        if self.config.consistency is not None:
            if consistency is None:
                raise ValueError("this monitor configuration checks consistency: it needs "
                                 "the calibration's 'consistency' section")
            self.consistency = ConsistencyCheck(consistency, self.config.consistency,
                                                replace(SLOW_REFERENCE, **receiver))
        horizons = len(consistency.horizons) if self.consistency and consistency else 0
        self.alarm = AlarmMachine(alarm_policy(detector.calibration, self.config, horizons))
        self._dropped: str | None = None
        self.last_consistency: ConsistencyResult | None = None
        """The consistency check's result for the last verdict (per horizon)."""
        self._last_fix: GpsFix | None = None
        self._last_gps: tuple[float, tuple[float, float]] | None = None
        """(fix time, GPS displacement ending there) of the last compared fix."""
        self._still = Standstill()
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
        self._pending_distance_m += float(np.hypot(body_disp_m[:, 0], body_disp_m[:, 1]).sum())
        self._pending_s += motion.duration_s
        self._pending_speed_sum += motion.speed_mps * motion.duration_s
        if self.consistency is not None:
            self.consistency.advance(self.reference, motion.window_heading_rad, body_disp_m,
                                     motion.heading_change_rad, motion.duration_s,
                                     motion.stationary, pred,
                                     motion.speed_mps * motion.duration_s)
        if not motion.stationary:
            self._still = Standstill()
        if fix is None:
            if self._pending_s > self.config.max_gap_s:
                self._lose_gps(motion)
            return None
        settle = self.config.standstill_settle_epochs
        # an anchor is only formed from fixes while no alarm is active
        anchor_ok = self.alarm.epoch_attack is AttackType.NONE or self._still.n >= settle
        still_offset, still_motion = 0.0, 0.0
        if motion.stationary:
            if anchor_ok:
                still_offset = self._still.offset(fix, settle)
            # relative over 0.5 s, so spoofed fixes may fill its window: a held offset shows
            # no motion, a fake drive-off goes on showing it
            still_motion = self._still.motion(fix, self.config.standstill_motion_window_s,
                                              self.config.standstill_motion_fixes)
        verdict = (self._judge(fix, still_offset, still_motion) if self._last_fix is not None
                   else None)
        self._last_fix = fix
        self._reset_pending()
        return verdict

    def restart_gps(self) -> None:
        """Forget the last fix (a new local frame, a receiver restart); keep the heading."""
        self._last_fix = None
        self._reset_pending()
        self._drop_track("gps restarted: positions in a new frame")

    def sensors_lost(self) -> None:
        """The CAN signals went stale: nothing since the last fix can be predicted."""
        self._last_fix = None
        self.reference.forget_heading()
        self._reset_pending()
        self._drop_track("vehicle sensors lost: nothing to dead-reckon with")

    @property
    def latched(self) -> AttackType:
        """The latched alarm's type (NONE when no alarm is latched)."""
        return self.alarm.alarm

    def take_clear_reason(self) -> str | None:
        """Why the latch was dropped outside a verdict (sensors lost, a new frame); once."""
        reason, self._dropped = self._dropped, None
        return reason

    def _drop_track(self, reason: str) -> None:
        if self.consistency is None:
            return
        self.consistency.reset()
        if self.alarm.drop():
            self._dropped = reason

    def _judge(self, fix: GpsFix, still_offset_m: float, still_motion_m: float) -> Verdict:
        assert self._last_fix is not None
        dt = self._pending_s
        gps = (fix.east_m - self._last_fix.east_m, fix.north_m - self._last_fix.north_m)
        pred = (self._pending_en[0], self._pending_en[1])
        gps_speed = math.hypot(*gps) / dt
        sensor_speed = self.reference.scale * self._pending_speed_sum / dt
        if self.reference.heading_known:
            disp_err = math.hypot(gps[0] - pred[0], gps[1] - pred[1])
        else:
            # no absolute heading yet: only the lengths can be compared
            disp_err = abs(math.hypot(*gps) - self.reference.scale * self._pending_distance_m)
        errors = Errors(disp_err, abs(gps_speed - sensor_speed), gps_speed, sensor_speed,
                        gps, pred, still_offset_m, still_motion_m)
        decision = self.detector.decide(errors, learn=self.alarm.epoch_attack is AttackType.NONE)
        stepped = self._stepped(gps)
        self._last_gps = (fix.t_s, gps)
        # a crawling car that covers less than half the threshold in an epoch cannot show
        # it however far its GPS track turns away: such a calm epoch says nothing
        blind = (0.0 < sensor_speed < self.config.crawl_mps and 2.0 * math.hypot(*pred)
                 < self.detector.calibration.displacement_threshold_m)
        attack = self.alarm.hold_epoch(decision, stepped, blind)
        if stepped:
            # the fixes jumped: a window across the jump measures the jump, not a crawl
            self._still = Standstill()
        elif decision.by_motion:
            # the fixes moved: where this standstill is can only be learnt afresh, but the
            # motion window stays (a fake drive-off ramping past a check keeps its alarm,
            # instead of flickering off while a new anchor settles)
            self._still = self._still.without_anchor()
        if attack is AttackType.NONE and decision.score < self.config.trust_score:
            self.reference.learn(gps, pred, dt)
        score = decision.score if attack is decision.attack else max(decision.score, 1.0)
        heading_known = self.reference.heading_known
        step = self.alarm.update(Evidence(
            fix.t_s, dt, decision, attack, _step_error(errors, heading_known), gps_speed,
            sensor_speed, self._horizons(fix) if self.consistency is not None else None,
            self._track(fix) if self.consistency is not None else None))
        if self.consistency is not None:
            self._follow_alarm(fix, step, decision, attack)
        return _verdict(fix.t_s, attack, score, decision, errors, heading_known, step,
                        self.take_clear_reason())

    def _horizons(self, fix: GpsFix) -> Callable[[tuple[float, float]], ConsistencyResult]:
        assert self.consistency is not None
        check, max_gap_s = self.consistency, self.config.max_gap_s

        def judge(jump_en: tuple[float, float]) -> ConsistencyResult:
            return check.judge(fix.t_s, fix.east_m - jump_en[0], fix.north_m - jump_en[1],
                               max_gap_s)
        return judge

    def _track(self, fix: GpsFix) -> Callable[[], TrackAgreement | None]:
        assert self.consistency is not None
        check = self.consistency

        def agreement() -> TrackAgreement | None:
            if not check.reference.heading_known:
                return None
            agreement = check.track_agrees(fix.east_m, fix.north_m)
            return None if agreement is None else TrackAgreement(*agreement)
        return agreement

    def _follow_alarm(self, fix: GpsFix, step: AlarmStep, decision: Decision,
                      attack: AttackType) -> None:
        """The consistency check follows the alarm: its track restarts when it is raised,
        it re-anchors when it clears, and it remembers and learns from clean fixes."""
        assert self.consistency is not None and self.config.consistency is not None
        assert step.result is not None
        self.last_consistency = step.result
        if step.raised_now:
            self.consistency.latch(fix.t_s, step.track_from)
        elif step.cleared is not None:
            # cleared, or unverified: the remembered fixes span the alarm either way
            self.consistency.reanchor(self.reference)
        clean = step.alarm is AttackType.NONE and attack is AttackType.NONE and not step.held
        trusted = (clean and decision.score < self.config.trust_score
                   and step.result.score < self.config.consistency.trust_fraction)
        self.consistency.on_fix(fix.t_s, fix.east_m, fix.north_m, clean, trusted,
                                self.config.max_gap_s)

    def _stepped(self, gps: tuple[float, float]) -> bool:
        """The GPS displacement jumped from the previous fix's: no car accelerates like
        that (a receiver re-locking, a spoofer letting go, multipath)."""
        assert self._last_fix is not None
        if self._last_gps is None or self._last_gps[0] != self._last_fix.t_s:
            return False
        prev = self._last_gps[1]
        return (math.hypot(gps[0] - prev[0], gps[1] - prev[1])
                > JUMP_SCORE * self.detector.calibration.displacement_threshold_m)

    def _lose_gps(self, motion: EpochMotion) -> None:
        self._last_fix = None
        self.alarm.forget_steps()
        if not motion.stationary:
            self.reference.forget_heading()
        self._reset_pending()

    def _reset_pending(self) -> None:
        self._pending_en = [0.0, 0.0]
        self._pending_distance_m = 0.0
        self._pending_s = 0.0
        self._pending_speed_sum = 0.0


def alarm_policy(cal: Calibration, config: MonitorConfig, horizons: int = 0) -> AlarmPolicy:
    """The alarm policy of ``cal``'s receiver class under ``config``: a receiver whose clean
    steps jump back holds steps back, any other confirms marginal onsets; ``horizons`` is
    how many the consistency check judges."""
    latching = config.consistency is not None
    agree_s = config.consistency.agree_s if config.consistency is not None else 0.0
    clear_z = config.consistency.clear_z if config.consistency is not None else 0.0
    return AlarmPolicy(hold_clear_epochs=config.hold_clear_epochs,
                       clear_score=config.clear_score, latching=latching,
                       step_revert_s=cal.step_revert_s, step_tolerance_m=step_tolerance_m(cal),
                       confirm_score=config.confirm_score, agree_s=agree_s, clear_z=clear_z,
                       moving_mps=cal.moving_speed_mps, horizons=horizons)


def _step_error(e: Errors, heading_known: bool) -> tuple[float, float]:
    """GPS − predicted displacement (m); with no heading yet, the length check's error
    along the GPS displacement (a standing car's is the displacement itself; a jump on
    the move mostly shows along the track, and its return undoes it there)."""
    gps = e.gps_en
    if heading_known:
        return (gps[0] - e.predicted_en[0], gps[1] - e.predicted_en[1])
    length = math.hypot(*gps)
    if length <= 0:
        return (0.0, 0.0)
    along = e.displacement_m * math.copysign(1.0, length - math.hypot(*e.predicted_en))
    return (along * gps[0] / length, along * gps[1] / length)


def _verdict(t_s: float, attack: AttackType, score: float, d: Decision, e: Errors,
             heading_known: bool, step: AlarmStep, dropped: str | None) -> Verdict:
    result = step.result
    return Verdict(t_s=t_s, attack=attack, score=score,
                   displacement_error_m=e.displacement_m, speed_error_mps=e.speed_mps,
                   epsilon_m=d.epsilon_m, deviation_m=d.deviation_m, static=d.static,
                   gps_speed_mps=e.gps_speed_mps, sensor_speed_mps=e.sensor_speed_mps,
                   gps_en=e.gps_en, predicted_en=e.predicted_en, heading_known=heading_known,
                   standstill_offset_m=e.standstill_offset_m,
                   standstill_motion_m=e.standstill_motion_m, latched=step.alarm,
                   consistency_score=result.score if result else 0.0,
                   consistency_residual_m=result.residual_m if result else 0.0,
                   consistency_horizon_s=result.horizon_s if result else 0.0,
                   consistency_test=result.test if result else "",
                   cleared=step.cleared or dropped, step_held=step.held,
                   alarm_state=step.state)
