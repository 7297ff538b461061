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
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.consistency import (
    SLOW_REFERENCE,
    ConsistencyCalibration,
    ConsistencyCheck,
    ConsistencyConfig,
    ConsistencyResult,
)
from gpsguard.core.detector import (
    JUMP_SCORE,
    AttackType,
    Calibration,
    Decision,
    Detector,
    Errors,
)
from gpsguard.core.motion import EpochMotion
from gpsguard.core.reference import OdometryReference, ReferenceConfig
from gpsguard.core.steps import StepHold, step_tolerance_m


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
    standstill_offset_m: float = 0.0
    standstill_motion_m: float = 0.0
    """Distance the standing car's fixes moved over the motion window (0: not judged)."""
    latched: AttackType = AttackType.NONE
    """The latched alarm's type (NONE when no alarm is latched, or latching is off)."""
    consistency_score: float = 0.0
    """Multi-horizon score: above 1 the GPS left the dead-reckoned track (0 when off)."""
    consistency_residual_m: float = 0.0
    """Largest GPS − dead-reckoning distance over the horizons judged."""
    consistency_horizon_s: float = 0.0
    """The horizon that gave ``consistency_score``."""
    consistency_test: str = ""
    """The test that gave it: ``z``, ``cusum`` or ``along-track`` (the odometer) ("": none)."""
    cleared: str | None = None
    """Set on the fix that cleared a latched alarm: why it cleared."""
    step_held: bool = False
    """The alarm is held back (see ``Monitor``): a position step that may be a multipath
    jump, or a marginal first anomaly awaiting a second flagged epoch. The per-epoch
    verdict stands, but it raises no alarm unless the step stays or the anomaly goes on."""

    @property
    def anomalous(self) -> bool:
        """This epoch's displacement disagrees (the paper's per-epoch verdict)."""
        return self.attack is not AttackType.NONE

    @property
    def alarm(self) -> bool:
        """The alarm the monitor raises for this fix: the per-epoch verdict (unless a
        step is held back) or a latch."""
        return (self.anomalous and not self.step_held) or self.latched is not AttackType.NONE

    @property
    def alarm_attack(self) -> AttackType:
        """The type to report for the alarm: the latch's (its onset type) or this epoch's."""
        return self.latched if self.latched is not AttackType.NONE else self.attack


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
MOVING_MPS = 0.5
"""Below this a speed shows no motion (as ``Calibration.moving_speed_mps``)."""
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
    """Detector + odometry reference, driven epoch by epoch. All state lives here.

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
        self._alarm = AttackType.NONE
        self._agree_s = 0.0
        self._dropped: str | None = None
        self._by_consistency = False
        self.last_consistency: ConsistencyResult | None = None
        """The consistency check's result for the last verdict (per horizon)."""
        self._last_fix: GpsFix | None = None
        self._latched = AttackType.NONE
        self._calm_epochs = 0
        self._last_gps: tuple[float, tuple[float, float]] | None = None
        """(fix time, GPS displacement ending there) of the last compared fix."""
        self._still = _Standstill()
        self._pending_en = [0.0, 0.0]
        self._pending_distance_m = 0.0
        self._pending_s = 0.0
        self._pending_speed_sum = 0.0
        cal = detector.calibration
        self._steps = (StepHold(cal.step_revert_s, step_tolerance_m(cal))
                       if self.consistency is not None and cal.step_revert_s > 0 else None)
        self._unconfirmed = False
        """A marginal first anomaly waits for a second flagged epoch (``confirm_score``)."""

    def update(self, motion: EpochMotion, body_disp_m: NDArray[np.float64],
               fix: GpsFix | None) -> Verdict | None:
        """Advance one epoch; returns a Verdict when ``fix`` could be compared."""
        pred = self.reference.predict_en(motion.window_heading_rad, body_disp_m)
        self.reference.advance(motion.heading_change_rad, motion.duration_s, motion.stationary)
        self._pending_en[0] += pred[0]
        self._pending_en[1] += pred[1]
        if body_disp_m.shape[0] == 1:  # numpy's scalar hypot: the array path's result, cheaper
            self._pending_distance_m += float(np.hypot(body_disp_m[0, 0], body_disp_m[0, 1]))
        else:
            self._pending_distance_m += float(np.hypot(body_disp_m[:, 0],
                                                       body_disp_m[:, 1]).sum())
        self._pending_s += motion.duration_s
        self._pending_speed_sum += motion.speed_mps * motion.duration_s
        if self.consistency is not None:
            self._advance_consistency(motion, body_disp_m, pred)
        if not motion.stationary:
            self._still = _Standstill()
        if fix is None:
            if self._pending_s > self.config.max_gap_s:
                self._lose_gps(motion)
            return None
        settle = self.config.standstill_settle_epochs
        # an anchor is only formed from fixes while no alarm is active
        anchor_ok = self._latched is AttackType.NONE or self._still.n >= settle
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
        return self._alarm

    def take_clear_reason(self) -> str | None:
        """Why the latch was dropped outside a verdict (sensors lost, a new frame); once."""
        reason, self._dropped = self._dropped, None
        return reason

    def _drop_track(self, reason: str) -> None:
        if self.consistency is None:
            return
        self.consistency.reset()
        if self._steps is not None:
            self._steps.reset()
        self._unconfirmed = False
        if self._alarm is not AttackType.NONE:
            self._alarm = AttackType.NONE
            self._dropped = reason

    def _advance_consistency(self, motion: EpochMotion, body_disp_m: NDArray[np.float64],
                             pred: tuple[float, float]) -> None:
        assert self.consistency is not None
        self.consistency.advance(self.reference, motion.window_heading_rad, body_disp_m,
                                 motion.heading_change_rad, motion.duration_s,
                                 motion.stationary, pred,
                                 motion.speed_mps * motion.duration_s)

    def _judge(self, fix: GpsFix, still_offset_m: float, still_motion_m: float) -> Verdict:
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
                        gps, pred, still_offset_m, still_motion_m)
        held = self._latched is not AttackType.NONE
        decision = self.detector.decide(errors, learn=not held)
        stepped = self._stepped(gps)
        self._last_gps = (fix.t_s, gps)
        # a crawling car that covers less than half the threshold in an epoch cannot show
        # it however far its GPS track turns away: such a calm epoch says nothing
        blind = (0.0 < sensor_speed < self.config.crawl_mps and 2.0 * math.hypot(*pred)
                 < self.detector.calibration.displacement_threshold_m)
        attack = self._hold(decision, stepped, blind)
        if stepped:
            # the fixes jumped: a window across the jump measures the jump, not a crawl
            self._still = _Standstill()
        elif decision.by_motion:
            # the fixes moved: where this standstill is can only be learnt afresh, but the
            # motion window stays (a fake drive-off ramping past a check keeps its alarm,
            # instead of flickering off while a new anchor settles)
            self._still = self._still.without_anchor()
        if attack is AttackType.NONE and decision.score < self.config.trust_score:
            self.reference.learn(gps, pred, dt)
        score = decision.score if attack is decision.attack else max(decision.score, 1.0)
        verdict = _verdict(fix.t_s, attack, score, decision, errors, self.reference.heading_known)
        if self.consistency is None:
            return verdict
        return self._latch(fix, verdict, decision, dt)

    def _latch(self, fix: GpsFix, verdict: Verdict, decision: Decision, dt: float) -> Verdict:
        """Judge the fix over the horizons; latch, hold or clear the alarm."""
        assert self.consistency is not None and self.config.consistency is not None
        cfg = self.config.consistency
        held, jump, raised = self._hold_step(fix, verdict, decision)
        if self._steps is None:
            held = self._await_confirmation(verdict, decision)
        result = self.consistency.judge(fix.t_s, fix.east_m - jump[0], fix.north_m - jump[1],
                                        self.config.max_gap_s)
        self.last_consistency = result
        cleared = None
        if self._alarm is AttackType.NONE:
            if raised is not AttackType.NONE:
                self._alarm = raised
                self._by_consistency = False
                self._agree_s = 0.0
                self.consistency.latch(fix.t_s, None)
            elif (verdict.anomalous and not held) or result.alarm:
                per_epoch = verdict.anomalous and not held
                self._alarm = verdict.attack if per_epoch else _drift_type(verdict, result)
                self._by_consistency = not per_epoch
                self._agree_s = 0.0
                self.consistency.latch(fix.t_s, None if verdict.anomalous else result)
        else:
            if (self._by_consistency and verdict.anomalous
                    and verdict.attack is not AttackType.SMALL_BIAS):
                # the per-epoch checks see its shape now: an attack the horizons caught early
                self._alarm = verdict.attack
                self._by_consistency = False
            if not self.consistency.reference.heading_known:
                # latched before any heading was known (a standstill since the start): there
                # is no track to dead-reckon once the car moves, so the per-epoch hold decides
                if verdict.attack is AttackType.NONE:
                    cleared = ("no heading to dead-reckon the latched track with; the per-epoch "
                               f"checks were calm for {self.config.hold_clear_epochs} epochs")
                    self._alarm = AttackType.NONE
                    self.consistency.reanchor(self.reference)
            else:
                agrees, residual, tolerance = self.consistency.track_agrees(fix.east_m,
                                                                            fix.north_m)
                # both must agree: the track (learning reference: a held offset shows) and the
                # slow reference, frozen since the last clean fix (a drift that goes on shows)
                # the odometer's scale is learnt, not frozen: its check must pass outright
                agrees = (agrees and result.z_score <= cfg.clear_z
                          and result.along_z_score <= 1.0 and not verdict.anomalous)
                self._agree_s = self._agree_s + dt if agrees else 0.0
                if self._agree_s >= cfg.agree_s - 1e-9:
                    cleared = (f"gps agrees with the dead-reckoned track for {self._agree_s:.1f} s "
                               f"(off by {residual:.2f} m, tolerance {tolerance:.2f} m; "
                               f"consistency z {result.z_score:.2f} of its threshold)")
                    self._alarm = AttackType.NONE
                    self.consistency.reanchor(self.reference)
        clean = self._alarm is AttackType.NONE and not verdict.anomalous and not held
        trusted = (clean and decision.score < self.config.trust_score
                   and result.score < cfg.trust_fraction)
        self.consistency.on_fix(fix.t_s, fix.east_m, fix.north_m, clean, trusted,
                                self.config.max_gap_s)
        return _with_consistency(verdict, self._alarm, result,
                                 cleared or self.take_clear_reason(),
                                 held and self._alarm is AttackType.NONE)

    def _hold_step(self, fix: GpsFix, verdict: Verdict,
                   decision: Decision) -> tuple[bool, tuple[float, float], AttackType]:
        """Position steps that may jump back (``core.steps``). Returns whether this fix's
        anomaly is held back, the jump to take off the fix for the horizons, and the type
        of an alarm to raise now (NONE: none)."""
        if self._steps is None or self._alarm is not AttackType.NONE:
            if self._steps is not None:
                self._steps.reset()
            return False, (0.0, 0.0), AttackType.NONE
        gps = verdict.gps_en
        if verdict.heading_known:
            err = (gps[0] - verdict.predicted_en[0], gps[1] - verdict.predicted_en[1])
        else:
            # no heading yet: the length check's error, along the GPS displacement (a
            # standing car's is the displacement itself; a jump on the move mostly shows
            # along the track, and its return undoes it there)
            length = math.hypot(*gps)
            along = verdict.displacement_error_m * math.copysign(1.0, length - math.hypot(
                *verdict.predicted_en))
            err = (along * gps[0] / length, along * gps[1] / length) if length > 0 else (0.0, 0.0)
        out = self._steps.judge(fix.t_s, err, decision.by_motion, verdict.anomalous,
                                verdict.attack)
        return out.held, out.jump_en, out.raised

    def _await_confirmation(self, verdict: Verdict, decision: Decision) -> bool:
        """Whether this fix's anomaly is held back as an unconfirmed marginal onset: the
        first flagged epoch (no alarm up) scored below ``confirm_score``, and no second
        epoch has been flagged while the per-epoch hold still carries it."""
        if (self.config.confirm_score <= 0.0 or self._alarm is not AttackType.NONE
                or not verdict.anomalous):
            self._unconfirmed = False  # nothing held, or the hold ran out on calm epochs
            return False
        if not decision.anomalous:
            return self._unconfirmed  # the hold bridging calm epochs after the onset
        if self._unconfirmed:
            self._unconfirmed = False  # a second flagged epoch: the anomaly goes on
            return False
        self._unconfirmed = decision.score < self.config.confirm_score
        return self._unconfirmed

    def _stepped(self, gps: tuple[float, float]) -> bool:
        """The GPS displacement jumped from the previous fix's: no car accelerates like
        that (a receiver re-locking, a spoofer letting go, multipath)."""
        assert self._last_fix is not None
        if self._last_gps is None or self._last_gps[0] != self._last_fix.t_s:
            return False
        prev = self._last_gps[1]
        return (math.hypot(gps[0] - prev[0], gps[1] - prev[1])
                > JUMP_SCORE * self.detector.calibration.displacement_threshold_m)

    def _hold(self, decision: Decision, stepped: bool, blind: bool = False) -> AttackType:
        """The alarm-hold state machine; returns the attack type to report."""
        if self.config.hold_clear_epochs <= 0:
            return decision.attack
        if decision.anomalous:
            if self._latched is AttackType.NONE or (decision.static and self._latched is
                                                    AttackType.SMALL_BIAS):
                self._latched = decision.attack
            self._calm_epochs = 0
            return self._latched
        if self._latched is AttackType.NONE:
            return AttackType.NONE
        calm = decision.score < self.config.clear_score
        if calm and blind and not stepped:
            return self._latched
        self._calm_epochs = self._calm_epochs + 1 if calm else 0
        # the hold bridges a smooth attack's small errors; a calm fix that the GPS stepped
        # into (the spoofer letting go, the receiver back on the truth) has nothing to bridge
        if self._calm_epochs >= self.config.hold_clear_epochs or (calm and stepped):
            self._latched = AttackType.NONE
            return AttackType.NONE
        return self._latched

    def _lose_gps(self, motion: EpochMotion) -> None:
        self._last_fix = None
        if self._steps is not None:
            self._steps.reset()
        if not motion.stationary:
            self.reference.forget_heading()
        self._reset_pending()

    def _reset_pending(self) -> None:
        self._pending_en = [0.0, 0.0]
        self._pending_distance_m = 0.0
        self._pending_s = 0.0
        self._pending_speed_sum = 0.0


class _Standstill:
    """Where a standing car stopped: the mean of its first fixes after the speedometer read 0.

    A car whose speedometer reads 0 cannot drive off, so every later fix of the standstill
    must stay near that anchor; the mean of several fixes keeps the anchor's own noise low.
    The anchor must allow for the crawl at both ends of a standstill (the wheel-speed
    sensors read 0 below about 1 km/h), which a slow drive-off takes seconds to exceed; the
    motion check (``motion``) compares fixes only ``window`` apart, so it allows the crawl's
    speed, not its whole distance.
    """

    def __init__(self) -> None:
        self.n = 0
        self.east_sum = 0.0
        self.north_sum = 0.0
        self.recent: deque[GpsFix] = deque()

    def offset(self, fix: GpsFix, settle: int) -> float:
        if self.n < settle:
            self.n += 1
            self.east_sum += fix.east_m
            self.north_sum += fix.north_m
            return 0.0
        return math.hypot(fix.east_m - self.east_sum / self.n, fix.north_m - self.north_sum / self.n)

    def without_anchor(self) -> _Standstill:
        """A standstill that keeps the recent fixes but forms its anchor again."""
        fresh = _Standstill()
        fresh.recent = self.recent
        return fresh

    def motion(self, fix: GpsFix, window_s: float, fixes: int) -> float:
        """Distance (m) from the mean of the ``fixes`` fixes ``window_s`` before this one to
        the mean of the newest ``fixes``; 0 until there are enough consecutive 0.1 s fixes."""
        if self.recent and fix.t_s - self.recent[-1].t_s > MOTION_MAX_STEP_S:
            self.recent.clear()  # a fix went missing (or a slower receiver): start again
        self.recent.append(fix)
        lag = round(window_s / MOTION_STEP_S)
        if len(self.recent) > lag + fixes:
            self.recent.popleft()
        if len(self.recent) < lag + fixes:
            return 0.0
        newest = list(self.recent)[-fixes:]
        earlier = list(self.recent)[:fixes]
        east = sum(f.east_m for f in newest) - sum(f.east_m for f in earlier)
        north = sum(f.north_m for f in newest) - sum(f.north_m for f in earlier)
        return math.hypot(east, north) / fixes


MOTION_STEP_S = 0.1
"""The standstill motion check works on a fix per 0.1 s epoch ..."""
MOTION_MAX_STEP_S = 0.15
"""... and restarts when two fixes are further apart than this."""


TURN_MIN_DEG = 5.0
"""A horizon disagreement this far off in direction, at about the same length, is a turn."""


def _drift_type(v: Verdict, result: ConsistencyResult) -> AttackType:
    """The type of an alarm the horizons raised, from the shape of the firing horizon's
    disagreement (as the per-epoch ``Detector._classify`` does for one epoch): the fake
    turn keeps the length and changes the direction, an overshoot falls short, a stop moves
    a standing car; anything else — a drift — is small-bias."""
    fired = next(h for h in result.horizons if h.horizon_s == result.horizon_s)
    gps_len = math.hypot(*fired.gps_en)
    dr_len = math.hypot(*fired.dead_reckoned_en)
    if v.sensor_speed_mps < MOVING_MPS <= v.gps_speed_mps:
        return AttackType.STOP
    if gps_len > 0 and dr_len > 0:
        angle = abs(math.remainder(math.atan2(fired.gps_en[1], fired.gps_en[0])
                                   - math.atan2(fired.dead_reckoned_en[1],
                                                fired.dead_reckoned_en[0]), math.tau))
        if abs(gps_len - dr_len) <= 0.25 * fired.residual_m and angle >= math.radians(
                TURN_MIN_DEG):
            return AttackType.TURN_BY_TURN
        if gps_len - dr_len < -0.75 * fired.residual_m:
            return AttackType.OVERSHOOT
    return AttackType.SMALL_BIAS


def _with_consistency(v: Verdict, latched: AttackType, result: ConsistencyResult,
                      cleared: str | None, step_held: bool) -> Verdict:
    return _evolve(v, latched=latched, consistency_score=result.score,
                   consistency_residual_m=result.residual_m,
                   consistency_horizon_s=result.horizon_s, consistency_test=result.test,
                   cleared=cleared, step_held=step_held)


def _evolve(v: Verdict, **changes: Any) -> Verdict:
    """``dataclasses.replace(v, **changes)`` without its per-call field introspection and
    re-validation (it was a sixth of the core loop's time): a copy of ``v``'s fields with
    ``changes`` over them. Only for fields ``Verdict`` has (``tests/test_detector.py``)."""
    new = object.__new__(Verdict)
    fields = new.__dict__
    fields.update(v.__dict__)
    fields.update(changes)
    return new


def _verdict(t_s: float, attack: AttackType, score: float, d: Decision, e: Errors,
             heading_known: bool) -> Verdict:
    return Verdict(t_s=t_s, attack=attack, score=score,
                   displacement_error_m=e.displacement_m, speed_error_mps=e.speed_mps,
                   epsilon_m=d.epsilon_m, deviation_m=d.deviation_m, static=d.static,
                   gps_speed_mps=e.gps_speed_mps, sensor_speed_mps=e.sensor_speed_mps,
                   gps_en=e.gps_en, predicted_en=e.predicted_en, heading_known=heading_known,
                   standstill_offset_m=e.standstill_offset_m,
                   standstill_motion_m=e.standstill_motion_m)
