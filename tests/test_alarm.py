"""The alarm's state machine (core/alarm.py): every state × evidence → next state, with its
reason, from a table; then both sides of ``unverified`` on a whole monitor."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pytest

from gpsguard.core.alarm import (
    AlarmMachine,
    AlarmPolicy,
    AlarmState,
    AlarmStep,
    Evidence,
    TrackAgreement,
    TrackModel,
)
from gpsguard.core.consistency import (
    ConsistencyCalibration,
    ConsistencyResult,
    ErrorModel,
    HorizonLimits,
    HorizonResult,
)
from gpsguard.core.detector import AttackType, Calibration, Decision, Detector
from gpsguard.core.monitor import GPSGUARD_LATCHED, GpsFix, Monitor, Verdict
from gpsguard.core.motion import MotionFrontEnd
from gpsguard.core.predictor import DeadReckoningPredictor

DT_S = 0.1
POLICY = AlarmPolicy(hold_clear_epochs=3, latching=True, confirm_score=1.5, agree_s=0.3,
                     clear_z=3.0, track=TrackModel(0.5, 0.0, 0.0, 0.0), vouch_s=10.0)
"""Marginal onsets confirmed; the track's bound 3·√2·0.5 = 2.1 m; horizons of 10 s."""
STEPS = replace(POLICY, step_revert_s=2.0, step_tolerance_m=1.0, confirm_score=0.0)
"""A receiver whose steps jump back: steps held for 2 s."""
EPOCH = AlarmPolicy(hold_clear_epochs=3)
"""No latching: the per-epoch verdict, with its hold, is the alarm."""


@dataclass(frozen=True)
class Fix:
    """One fix's evidence, in a table's words."""

    score: float = 0.0
    """The per-epoch score (over 1: flagged, as small-bias)."""
    error_en: tuple[float, float] = (0.0, 0.0)
    horizon_z: float = 0.0
    """The 10 s horizon's z over its threshold (over 1: its alarm)..."""
    horizon_age_s: float = 10.0
    """... on a comparison with a fix this old."""
    track_m: float = 0.5
    """The fix's distance from the latched track (its tolerance: 1 m)."""


CALM = Fix()
MARGINAL = Fix(score=1.2)
CLEAR = Fix(score=4.0, error_en=(0.4, 0.0))
STEP = Fix(score=4.0, error_en=(3.0, 0.0))
BACK = Fix(score=4.0, error_en=(-3.0, 0.0))
HORIZON = Fix(horizon_z=1.5)
DRIFTING_ON = Fix(horizon_z=1.5, track_m=1.5)
"""The horizons fail on a comparison no older than the longest horizon: a drift goes on."""
TOO_OLD = Fix(horizon_z=1.5, horizon_age_s=20.0, track_m=1.5)
"""The horizons fail only on a comparison older than the longest horizon (``vouch_s``)."""
HELD_OFFSET = Fix(track_m=8.0)
"""Off the track by more than its bound (2.1 m): the track tells the offset."""
WANDER = Fix(track_m=1.5)
"""Off the track by less than its bound, more than its tolerance: nothing vouches."""


def _result(z: float, age_s: float) -> ConsistencyResult:
    h = HorizonResult(10.0, age_s, 10.0 * z, 10.0, 100.0, 0.0, z, 0.0, 1.0,
                      (100.0, 0.0), (100.0, 0.0))
    return ConsistencyResult((h,), z, 10.0, "z" if z > 0 else "")


class Run:
    """Feeds ``Fix``es to one machine at 10 Hz."""

    def __init__(self, policy: AlarmPolicy) -> None:
        self.machine = AlarmMachine(policy)
        self.t_s = 0.0
        self.peak_m = 0.0

    def feed(self, fix: Fix) -> AlarmStep:
        self.t_s += DT_S
        flagged = fix.score > 1.0
        decision = Decision(AttackType.SMALL_BIAS if flagged else AttackType.NONE, fix.score,
                            1.0, 0.0, static=flagged, by_motion=flagged)
        attack = self.machine.hold_epoch(decision, stepped=False, blind=False)

        def track() -> TrackAgreement:
            self.peak_m = max(self.peak_m, fix.track_m)
            return TrackAgreement(fix.track_m <= 1.0, fix.track_m, 1.0, self.peak_m)

        def horizons(jump_en: tuple[float, float]) -> ConsistencyResult:
            return _result(fix.horizon_z, fix.horizon_age_s)

        latching = self.machine.policy.latching
        step = self.machine.update(Evidence(self.t_s, DT_S, decision, attack, fix.error_en,
                                            10.0, 10.0, horizons if latching else None,
                                            track if latching else None))
        if step.raised_now or step.cleared:
            self.peak_m = 0.0
        return step

    def feed_all(self, fixes: list[Fix]) -> None:
        for fix in fixes:
            self.feed(fix)


RAISED = [CLEAR, CALM, CALM, DRIFTING_ON]
"""A per-epoch alarm whose per-epoch hold has run out, the horizons failing."""

TRANSITIONS: list[tuple[str, AlarmPolicy, list[Fix], Fix, AlarmState, str]] = [
    # (name, policy, fixes to reach the state, the fix, the next state, in its reason)
    ("calm stays calm", POLICY, [], CALM, AlarmState.CALM, ""),
    ("calm: a marginal anomaly is pending", POLICY, [], MARGINAL, AlarmState.PENDING,
     "marginal first anomaly"),
    ("calm: a clear anomaly raises", POLICY, [], CLEAR, AlarmState.RAISED,
     "per-epoch checks: small_bias"),
    ("calm: the horizons raise", POLICY, [], HORIZON, AlarmState.RAISED,
     "10 s horizon's z test"),
    ("pending: a second flagged epoch raises", POLICY, [MARGINAL], MARGINAL,
     AlarmState.RAISED, "per-epoch checks"),
    ("pending: the marginal anomaly stops", POLICY, [MARGINAL, CALM, CALM], CALM,
     AlarmState.CALM, "held onset ended without an alarm"),
    ("calm: a step is pending", STEPS, [], STEP, AlarmState.PENDING, "step that may jump back"),
    ("pending: the step jumps back, still held", STEPS, [STEP], BACK, AlarmState.PENDING,
     "step that may jump back"),
    ("pending: after the jump back it ends", STEPS, [STEP, BACK, CALM, CALM], CALM,
     AlarmState.CALM, "held onset ended without an alarm"),
    ("pending: steps that go on raise", STEPS, [STEP, STEP], STEP, AlarmState.RAISED,
     "a held step went on"),
    ("raised: the track agrees, clearing", POLICY, RAISED, CALM, AlarmState.CLEARING,
     "agrees with the track"),
    ("clearing: agreement for agree_s clears", POLICY, [*RAISED, CALM, CALM], CALM,
     AlarmState.CALM, "gps agrees with the dead-reckoned track for 0.3 s"),
    ("clearing: a disagreement, raised again", POLICY, [*RAISED, CALM], HELD_OFFSET,
     AlarmState.RAISED, "per-epoch checks"),
    ("raised: a held offset the track tells stays", POLICY, [*RAISED, HELD_OFFSET] * 5,
     HELD_OFFSET, AlarmState.RAISED, "per-epoch checks"),
    ("raised: a drift that goes on stays", POLICY, [*RAISED, DRIFTING_ON, DRIFTING_ON],
     DRIFTING_ON, AlarmState.RAISED, "per-epoch checks"),
    ("raised: nothing vouches for agree_s, unverified", POLICY, [*RAISED, WANDER, WANDER],
     WANDER, AlarmState.UNVERIFIED, "unverified: the track dead-reckoned"),
    ("raised: horizons too old to vouch, unverified", POLICY, [*RAISED, TOO_OLD, TOO_OLD],
     TOO_OLD, AlarmState.UNVERIFIED, "no horizon of 10 s or less fails"),
    ("unverified: until the reference vouches again", POLICY, [*RAISED, *[WANDER] * 3],
     CALM, AlarmState.UNVERIFIED, "unverified"),
    ("unverified: the reference vouches again", POLICY, [*RAISED, *[WANDER] * 3, *[CALM] * 105],
     CALM, AlarmState.CALM, "the horizons vouch again"),
    ("unverified: new evidence raises", POLICY, [*RAISED, *[WANDER] * 3], CLEAR,
     AlarmState.RAISED, "per-epoch checks"),
    ("not latching: an anomaly raises", EPOCH, [], CLEAR, AlarmState.RAISED,
     "per-epoch checks"),
    ("not latching: the hold runs out, calm", EPOCH, [CLEAR, CALM, CALM], CALM,
     AlarmState.CALM, "per-epoch checks are calm"),
]


@pytest.mark.parametrize("policy, before, fix, state, reason",
                         [t[1:] for t in TRANSITIONS], ids=[t[0] for t in TRANSITIONS])
def test_each_transition(policy: AlarmPolicy, before: list[Fix], fix: Fix,
                         state: AlarmState, reason: str) -> None:
    run = Run(policy)
    run.feed_all(before)
    step = run.feed(fix)
    assert step.state is state and reason in step.reason
    raised = state in (AlarmState.RAISED, AlarmState.CLEARING) and policy.latching
    assert (step.alarm is not AttackType.NONE) == raised


def test_every_state_is_reached_by_the_table() -> None:
    assert {t[4] for t in TRANSITIONS} == set(AlarmState)


def test_losing_the_track_drops_the_alarm_with_its_reason() -> None:
    run = Run(POLICY)
    run.feed(CLEAR)
    assert run.machine.drop("vehicle sensors lost")
    assert run.machine.state is AlarmState.CALM and run.machine.reason == "vehicle sensors lost"
    assert run.machine.alarm is AttackType.NONE and not run.machine.drop("again")


def test_the_track_bound_grows_with_the_receivers_wander_and_the_distance() -> None:
    model = TrackModel(gps_noise_m=0.5, wander_sigma_m=10.0, wander_tau_s=60.0,
                       scale_sigma=0.003)
    assert model.bound_m(0.0, 0.0, 0.0) == pytest.approx(3.0 * math.sqrt(0.5))
    assert (model.bound_m(0.0, 60.0, 0.0) < model.bound_m(0.0, 600.0, 0.0)
            < 3.0 * math.sqrt(0.5 + 2 * 10.0 ** 2))
    assert model.bound_m(0.0, 0.0, 10_000.0) == pytest.approx(3.0 * math.hypot(
        math.sqrt(0.5), 30.0))


# -- both sides of ``unverified`` on a monitor -------------------------------------------

WANDERING = ConsistencyCalibration(
    ErrorModel(gps_noise_m=0.3, distance_sigma=0.0, bias_sigma_rps=1e-4,
               track_distance_sigma=0.01, markov_sigma_m=5.0, markov_tau_s=60.0),
    (HorizonLimits(10.0, 4.0, 3.6, 30.0), HorizonLimits(60.0, 4.0, 3.6, 30.0)))
"""A consumer receiver's wandering error (σ 5 m, τ 60 s)."""
WIDE = Calibration(displacement_threshold_m=5.0, speed_threshold_mps=5.0, mu0_m=0.0,
                   sigma0_m=1.0, n0=1000)
"""Per-epoch thresholds no 0.1 s step here reaches: only the horizons can raise."""
SPEED_MPS = 10.0


def drive(seconds: float, offset: Callable[[float], tuple[float, float]],
          gyro_bias_dps: float = 0.0) -> list[Verdict]:
    """East at 10 m/s, a perfect GPS plus ``offset(t)``, a gyro reading ``gyro_bias_dps``."""
    monitor = Monitor(Detector(WIDE), config=GPSGUARD_LATCHED, consistency=WANDERING)
    fe, dr = MotionFrontEnd(), DeadReckoningPredictor()
    speed, yaw = np.full(10, SPEED_MPS), np.full(10, gyro_bias_dps)
    verdicts = []
    for k in range(1, int(seconds * 10) + 1):
        t = 0.1 * k
        motion = fe.process(speed, yaw)
        oe, on = offset(t)
        v = monitor.update(motion, dr.predict_body(motion.features),
                           GpsFix(t, SPEED_MPS * t + oe, on))
        if v is not None:
            verdicts.append(v)
    return verdicts


def sideways(size_m: float) -> Callable[[float], tuple[float, float]]:
    """The GPS moves ``size_m`` north over 5 s from 80 s, and stays there."""
    return lambda t: (0.0, size_m * min(max(t - 80.0, 0.0) / 5.0, 1.0))


def alarms(verdicts: list[Verdict]) -> list[tuple[Verdict, Verdict | None]]:
    """(onset, the verdict that ended it or None) of every alarm."""
    out: list[tuple[Verdict, Verdict | None]] = []
    onset = None
    for v in verdicts:
        if v.alarm and onset is None:
            onset = v
        elif not v.alarm and onset is not None:
            out.append((onset, v))
            onset = None
    return out + ([(onset, None)] if onset is not None else [])


def test_a_clean_wander_the_track_cannot_tell_leaves_raised_within_a_bounded_time() -> None:
    # a receiver's wander of 14 m, the gyro off by 0.005 deg/s: the horizons raise, and
    # the GPS never comes back to the track; the track cannot tell 14 m from its own
    # error (3·√2·5 m once the wander is old), nor can the horizons once re-anchored
    verdicts = drive(300.0, sideways(14.0), gyro_bias_dps=0.005)
    raised = alarms(verdicts)
    assert raised
    for onset, ended in raised:
        assert not onset.anomalous and "horizon" in onset.alarm_reason
        assert ended is not None and ended.t_s - onset.t_s < 60.0
    assert any(ended is not None and ended.alarm_state is AlarmState.UNVERIFIED
               and "unverified" in (ended.cleared or "") for _, ended in raised)
    # the reference vouches again after the longest horizon
    assert verdicts[-1].alarm_state is AlarmState.CALM


def test_a_held_offset_the_track_can_tell_stays_raised() -> None:
    verdicts = drive(300.0, sideways(60.0), gyro_bias_dps=0.005)
    onset = next(v for v in verdicts if v.alarm)
    assert all(v.alarm and v.alarm_state is AlarmState.RAISED
               for v in verdicts if v.t_s > onset.t_s)
