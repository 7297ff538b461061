"""The alarm's state machine (core/alarm.py): every state × evidence → next state, from a table."""

from __future__ import annotations

from dataclasses import dataclass, replace

import pytest

from gpsguard.core.alarm import (
    AlarmMachine,
    AlarmPolicy,
    AlarmState,
    AlarmStep,
    Evidence,
    TrackAgreement,
)
from gpsguard.core.consistency import ConsistencyResult, HorizonResult
from gpsguard.core.detector import AttackType, Decision

DT_S = 0.1
POLICY = AlarmPolicy(hold_clear_epochs=3, latching=True, confirm_score=1.5, agree_s=0.3,
                     clear_z=3.0, horizons=2)
"""Marginal onsets confirmed; an alarm clears after the GPS agrees for 0.3 s; two horizons."""
STEPS = replace(POLICY, step_revert_s=2.0, step_tolerance_m=1.0, confirm_score=0.0)
"""A receiver whose steps jump back: steps held for 2 s."""
EPOCH = AlarmPolicy(hold_clear_epochs=3)
"""No latching: the per-epoch verdict, with its hold, is the alarm."""
TRACK_TOLERANCE_M = 1.0


@dataclass(frozen=True)
class Fix:
    """One fix's evidence, in a table's words."""

    score: float = 0.0
    """The per-epoch score (over 1: flagged, as small-bias)."""
    error_en: tuple[float, float] = (0.0, 0.0)
    """GPS − predicted displacement of this fix, m."""
    horizon_z: float = 0.0
    """The 10 s horizon's z over its threshold (over 1: its alarm)."""
    track_m: float | None = 0.5
    """The fix's distance from the track dead-reckoned from the onset (None: no track)."""
    bound_m: float = 0.0
    """What the track's own error explains (m): its age has grown it past ``track_m``."""
    judged: int = 1
    """Horizons judged (``POLICY`` has two: both judged, the history is rebuilt)."""


CALM = Fix()
MARGINAL = Fix(score=1.2)
CLEAR = Fix(score=4.0, error_en=(0.4, 0.0))
STEP = Fix(score=4.0, error_en=(3.0, 0.0))
BACK = Fix(score=4.0, error_en=(-3.0, 0.0))
HORIZON = Fix(horizon_z=1.5)
OFF_TRACK = Fix(track_m=1.5)
"""Calm per-epoch checks and horizons, but off the track by more than its tolerance."""
HELD_OFFSET = Fix(track_m=8.0)
UNTRACKED = Fix(track_m=None)
"""Calm, and no track to check against (none existed at the onset)."""
UNTRACKED_CLEAR = replace(CLEAR, track_m=None)
DRIFTED = Fix(track_m=8.0, bound_m=10.0)
"""Calm, off the track, and within the track's own bound: it cannot tell any more."""
REBUILT = Fix(judged=2)
"""Calm, every horizon judged again."""


def _result(z: float, judged: int = 1) -> ConsistencyResult:
    h = HorizonResult(10.0, 10.0, 10.0 * z, 10.0, 100.0, 0.0, z, 0.0, 1.0,
                      (100.0, 0.0), (100.0, 0.0))
    return ConsistencyResult((h,) * judged, z, 10.0, "z" if z > 0 else "")


class Run:
    """Feeds ``Fix``es to one machine at 10 Hz."""

    def __init__(self, policy: AlarmPolicy) -> None:
        self.machine = AlarmMachine(policy)
        self.t_s = 0.0

    def feed(self, fix: Fix) -> AlarmStep:
        self.t_s += DT_S
        flagged = fix.score > 1.0
        decision = Decision(AttackType.SMALL_BIAS if flagged else AttackType.NONE, fix.score,
                            1.0, 0.0, static=flagged, by_motion=flagged)
        attack = self.machine.hold_epoch(decision, stepped=False, blind=False)

        def track() -> TrackAgreement | None:
            if fix.track_m is None:
                return None
            return TrackAgreement(fix.track_m <= TRACK_TOLERANCE_M, fix.track_m,
                                  TRACK_TOLERANCE_M, fix.bound_m, 60.0)

        def horizons(jump_en: tuple[float, float]) -> ConsistencyResult:
            return _result(fix.horizon_z, fix.judged)

        latching = self.machine.policy.latching
        return self.machine.update(Evidence(self.t_s, DT_S, decision, attack, fix.error_en,
                                            10.0, 10.0, horizons if latching else None,
                                            track if latching else None))

    def feed_all(self, fixes: list[Fix]) -> None:
        for fix in fixes:
            self.feed(fix)


RAISED = [CLEAR, CALM, CALM, OFF_TRACK]
"""A per-epoch alarm whose per-epoch hold has run out while the GPS is off the track."""
UNVERIFIED = [*RAISED, DRIFTED, DRIFTED, DRIFTED]
"""…whose disagreement the track's own bound then covers for agree_s: unverified."""

TRANSITIONS: list[tuple[str, AlarmPolicy, list[Fix], Fix, AlarmState, str]] = [
    # (name, policy, fixes to reach the state, the fix, the next state, in its clear reason)
    ("calm stays calm", POLICY, [], CALM, AlarmState.CALM, ""),
    ("calm: a marginal anomaly is pending", POLICY, [], MARGINAL, AlarmState.PENDING, ""),
    ("calm: a clear anomaly raises", POLICY, [], CLEAR, AlarmState.RAISED, ""),
    ("calm: the horizons raise", POLICY, [], HORIZON, AlarmState.RAISED, ""),
    ("pending: a second flagged epoch raises", POLICY, [MARGINAL], MARGINAL,
     AlarmState.RAISED, ""),
    ("pending: the hold carries it over calm epochs", POLICY, [MARGINAL, CALM], CALM,
     AlarmState.PENDING, ""),
    ("pending: the marginal anomaly stops", POLICY, [MARGINAL, CALM, CALM], CALM,
     AlarmState.CALM, ""),
    ("calm: a step is pending", STEPS, [], STEP, AlarmState.PENDING, ""),
    ("pending: the step jumps back, still held", STEPS, [STEP], BACK, AlarmState.PENDING, ""),
    ("pending: steps that go on raise", STEPS, [STEP] * 25, STEP, AlarmState.RAISED, ""),
    ("raised: held while the per-epoch hold carries it", POLICY, [CLEAR], CALM,
     AlarmState.RAISED, ""),
    ("raised: off the track stays raised", POLICY, RAISED, OFF_TRACK, AlarmState.RAISED, ""),
    ("raised: the track agrees, clearing", POLICY, RAISED, CALM, AlarmState.CLEARING, ""),
    ("clearing: agreement for agree_s clears", POLICY, [*RAISED, CALM, CALM], CALM,
     AlarmState.CALM, "gps agrees with the dead-reckoned track for 0.3 s"),
    ("clearing: a disagreement, raised again", POLICY, [*RAISED, CALM], HELD_OFFSET,
     AlarmState.RAISED, ""),
    ("clearing: the horizons fail, raised again", POLICY, [*RAISED, CALM], Fix(horizon_z=3.5),
     AlarmState.RAISED, ""),
    ("raised: a held offset the track tells stays", POLICY, [*RAISED, *[HELD_OFFSET] * 50],
     HELD_OFFSET, AlarmState.RAISED, ""),
    ("raised: the track's bound covers it, not yet for agree_s", POLICY, RAISED, DRIFTED,
     AlarmState.RAISED, ""),
    ("raised: the track's bound covers it for agree_s, unverified", POLICY,
     [*RAISED, DRIFTED, DRIFTED], DRIFTED, AlarmState.UNVERIFIED,
     "unverified: the dead-reckoned track, 60 s old, can no longer tell the gps"),
    ("raised: covered, but the per-epoch checks flag", POLICY, [*RAISED, DRIFTED, DRIFTED],
     replace(DRIFTED, score=4.0), AlarmState.RAISED, ""),
    ("raised: covered, but the horizons fail", POLICY, [*RAISED, DRIFTED, DRIFTED],
     replace(DRIFTED, horizon_z=3.5), AlarmState.RAISED, ""),
    ("raised: a held offset beyond the track's bound stays", POLICY,
     [*RAISED, *[replace(HELD_OFFSET, bound_m=5.0)] * 50], replace(HELD_OFFSET, bound_m=5.0),
     AlarmState.RAISED, ""),
    ("unverified: stays while the horizons rebuild", POLICY, UNVERIFIED, CALM,
     AlarmState.UNVERIFIED, ""),
    ("unverified: every horizon judged again, calm", POLICY, [*UNVERIFIED, CALM], REBUILT,
     AlarmState.CALM, ""),
    ("unverified: the per-epoch checks flag, raised again", POLICY, UNVERIFIED, CLEAR,
     AlarmState.RAISED, ""),
    ("unverified: the fresh horizons flag, raised again", POLICY, UNVERIFIED, HORIZON,
     AlarmState.RAISED, ""),
    ("unverified: a marginal anomaly is pending", POLICY, UNVERIFIED, MARGINAL,
     AlarmState.PENDING, ""),
    ("raised with no track: held while the per-epoch hold carries it", POLICY,
     [UNTRACKED_CLEAR, UNTRACKED], UNTRACKED, AlarmState.RAISED, ""),
    ("raised with no track: the per-epoch hold running out clears", POLICY,
     [UNTRACKED_CLEAR, UNTRACKED, UNTRACKED], UNTRACKED, AlarmState.CALM,
     "no dead-reckoned track to check the latched alarm against"),
    ("raised with a track: the per-epoch hold running out is not enough", POLICY,
     [CLEAR, OFF_TRACK, OFF_TRACK], OFF_TRACK, AlarmState.RAISED, ""),
    ("not latching: an anomaly raises", EPOCH, [], CLEAR, AlarmState.RAISED, ""),
    ("not latching: the hold carries it", EPOCH, [CLEAR, CALM], CALM, AlarmState.RAISED, ""),
    ("not latching: the hold runs out, calm", EPOCH, [CLEAR, CALM, CALM], CALM,
     AlarmState.CALM, ""),
]


@pytest.mark.parametrize("policy, before, fix, state, reason",
                         [t[1:] for t in TRANSITIONS], ids=[t[0] for t in TRANSITIONS])
def test_each_transition(policy: AlarmPolicy, before: list[Fix], fix: Fix,
                         state: AlarmState, reason: str) -> None:
    run = Run(policy)
    run.feed_all(before)
    step = run.feed(fix)
    assert step.state is state
    assert reason in (step.cleared or "") and bool(reason) == (step.cleared is not None)
    latched = state in (AlarmState.RAISED, AlarmState.CLEARING) and policy.latching
    assert (step.alarm is not AttackType.NONE) == latched


def test_every_state_is_reached_by_the_table() -> None:
    assert {t[4] for t in TRANSITIONS} == set(AlarmState)


def test_losing_the_track_drops_the_alarm() -> None:
    run = Run(POLICY)
    run.feed(CLEAR)
    assert run.machine.drop()
    assert run.machine.state is AlarmState.CALM and run.machine.alarm is AttackType.NONE
    assert not run.machine.drop()


def test_an_unverified_alarm_pending_again_returns_to_unverified() -> None:
    run = Run(POLICY)
    run.feed_all([*UNVERIFIED, MARGINAL])
    assert run.feed(CALM).state is AlarmState.PENDING  # the hold carries the marginal onset
    run.feed_all([CALM, CALM])
    assert run.machine.state is AlarmState.UNVERIFIED


def test_losing_the_track_ends_unverified() -> None:
    run = Run(POLICY)
    run.feed_all(UNVERIFIED)
    assert run.machine.state is AlarmState.UNVERIFIED
    assert not run.machine.drop()  # no alarm was up
    assert run.machine.state is AlarmState.CALM
