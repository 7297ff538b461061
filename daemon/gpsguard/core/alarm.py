"""The alarm: one state machine over the per-epoch checks and the consistency horizons.

The monitor computes the errors and the evidence; this machine decides. Its states:

- ``calm``: no alarm;
- ``pending``: an anomaly is held back — a position step that may jump back (a consumer
  receiver's multipath, ``core.steps``) or a marginal first anomaly awaiting a second
  flagged epoch. The per-epoch verdict stands, no alarm is raised;
- ``raised``: the spoofing alarm, raised by the per-epoch checks or by the horizons;
- ``clearing``: raised, and the GPS agrees with the track dead-reckoned from the onset;
  after ``agree_s`` of agreement the alarm clears (back to ``calm``, with the reason);
- ``unverified``: the alarm's only evidence left was the disagreement with that track, and
  the track's own error bound (``TrackAgreement.bound_m``: the calibrated gyro bias over
  its lever, the heading and scale error over its distance, the receiver's wander over its
  age) had grown to cover it for ``agree_s``: the reference is too old to tell a spoofed
  GPS from its own drift. The GPS is no longer called spoofed (no alarm), the consistency
  check re-anchors on the monitor's reference, and the state returns to ``calm`` once
  every horizon is judged again on fixes since then, or to ``raised`` if the per-epoch
  checks or those fresh horizons flag. A held offset the bound does not cover stays
  ``raised``.

Evidence for one alarm comes in one ``Evidence`` per fix; a later kind (the receiver's own
flags) is a field there and a guard of these transitions, not a second machine.

Every fix goes through ``update``; the per-epoch checks' hold, which carries a flagged
epoch's type across up to ``hold_clear_epochs`` calm ones (the verdict's ``attack``), is
its first step, ``hold_epoch``, taken before the monitor's reference learns from the fix.
How an onset is held back is the receiver's ``AlarmPolicy``: a receiver whose clean steps
jump back (``Calibration.step_revert_s`` > 0) holds steps; otherwise a marginal onset
waits for confirmation.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from gpsguard.core.consistency import ConsistencyResult
from gpsguard.core.detector import AttackType, Decision, classify
from gpsguard.core.steps import StepHold

TURN_MIN_DEG = 5.0
"""A horizon disagreement this far off in direction, at about the same length, is a turn."""


def horizon_type(result: ConsistencyResult, gps_speed_mps: float, sensor_speed_mps: float,
                 moving_mps: float) -> AttackType:
    """The type of an alarm the horizons raised: ``classify`` on the firing horizon's
    disagreement, a turn only if its direction is off by ``TURN_MIN_DEG``."""
    fired = next(h for h in result.horizons if h.horizon_s == result.horizon_s)
    (ge, gn), (de, dn) = fired.gps_en, fired.dead_reckoned_en
    angle = abs(math.remainder(math.atan2(gn, ge) - math.atan2(dn, de), math.tau))
    return classify(fired.gps_en, fired.dead_reckoned_en, fired.residual_m, gps_speed_mps,
                    sensor_speed_mps, moving_mps, angle >= math.radians(TURN_MIN_DEG))


class AlarmState(enum.Enum):
    CALM = "calm"
    PENDING = "pending"
    RAISED = "raised"
    CLEARING = "clearing"
    UNVERIFIED = "unverified"


@dataclass(frozen=True)
class AlarmPolicy:
    """How one receiver class's alarm is held, raised and cleared."""

    hold_clear_epochs: int = 0
    """Calm epochs (score below ``clear_score``) that end the per-epoch hold; 0 = none."""
    clear_score: float = 0.5
    latching: bool = False
    """The horizons judge every fix and their alarm latches (``MonitorConfig.consistency``)."""
    step_revert_s: float = 0.0
    """Onsets: hold a step back this long for it to jump back (0: confirm instead)."""
    step_tolerance_m: float = 0.0
    confirm_score: float = 0.0
    """Onsets without step holding: a first anomaly scoring below this waits for a second
    flagged epoch (0 = every anomaly alarms at once)."""
    agree_s: float = 3.0
    clear_z: float = 3.0
    moving_mps: float = 0.5
    horizons: int = 0
    """How many horizons the consistency check has: ``unverified`` ends once a result
    judges them all again (0: at the first judged result)."""


@dataclass(frozen=True)
class TrackAgreement:
    """A fix against the track dead-reckoned from the onset."""

    agrees: bool
    residual_m: float
    tolerance_m: float
    """The GPS agrees within this (m): it has come back."""
    bound_m: float
    """What the track's drift since its start explains (m; ``clear_sigmas`` × its σ, 0
    while its start alone explains the residual): a residual within it cannot tell a
    spoofed GPS from that drift."""
    age_s: float
    """Time the track has been dead-reckoned (s)."""


@dataclass(frozen=True)
class Evidence:
    """One fix's evidence for the alarm, after ``hold_epoch``."""

    t_s: float
    dt_s: float
    decision: Decision
    attack: AttackType
    """The per-epoch verdict with its hold (``hold_epoch``'s answer)."""
    step_error_en: tuple[float, float]
    """GPS − predicted displacement (m): the step a held step adds up."""
    gps_speed_mps: float
    sensor_speed_mps: float
    horizons: Callable[[tuple[float, float]], ConsistencyResult] | None = None
    """Judges the fix over the horizons, less the offset a held step took off (None:
    not latching)."""
    track: Callable[[], TrackAgreement | None] | None = None
    """The fix against the track dead-reckoned from the onset (None: no track to check
    against — no heading to dead-reckon with, or no clean fix with a known heading before
    the onset); asked only while raised."""


@dataclass(frozen=True)
class AlarmStep:
    """What the machine decided for one fix."""

    state: AlarmState
    alarm: AttackType
    """The latched alarm's type (NONE: none latched)."""
    held: bool
    """The fix's anomaly is held back (``pending``)."""
    result: ConsistencyResult | None = None
    raised_now: bool = False
    track_from: ConsistencyResult | None = None
    """On ``raised_now``: the horizons' result the track restarts from (None: the last
    clean fix)."""
    cleared: str | None = None
    """Set on the fix that cleared the alarm, or left it for ``unverified``: why."""


class AlarmMachine:
    """The module docstring's machine for one monitor."""

    def __init__(self, policy: AlarmPolicy) -> None:
        self.policy = policy
        self.alarm = AttackType.NONE
        self.epoch_attack = AttackType.NONE
        """The per-epoch hold's type (NONE: no flagged epoch being carried)."""
        self._calm_epochs = 0
        self._by_horizons = False
        self._agree_s = 0.0
        self._explained_s = 0.0
        """How long the track's own bound has covered its disagreement (raised)."""
        self.unverified = False
        """The alarm went ``unverified``: no alarm, the horizons rebuilding their history."""
        self._steps = (StepHold(policy.step_revert_s, policy.step_tolerance_m)
                       if policy.latching and policy.step_revert_s > 0 else None)
        self._after_jump_back = False
        """A step jumped back: the per-epoch hold still carrying it is held back too."""
        self._unconfirmed = False
        """A marginal first anomaly waits for a second flagged epoch."""

    @property
    def state(self) -> AlarmState:
        if self.alarm is not AttackType.NONE:
            return AlarmState.CLEARING if self._agree_s > 0.0 else AlarmState.RAISED
        return AlarmState.UNVERIFIED if self.unverified else AlarmState.CALM

    def hold_epoch(self, decision: Decision, stepped: bool, blind: bool) -> AttackType:
        """The per-epoch hold; returns the attack type to report for this epoch."""
        policy = self.policy
        if policy.hold_clear_epochs <= 0:
            return decision.attack
        if decision.anomalous:
            if self.epoch_attack is AttackType.NONE or (
                    decision.static and self.epoch_attack is AttackType.SMALL_BIAS):
                self.epoch_attack = decision.attack
            self._calm_epochs = 0
            return self.epoch_attack
        if self.epoch_attack is AttackType.NONE:
            return AttackType.NONE
        calm = decision.score < policy.clear_score
        if calm and blind and not stepped:
            return self.epoch_attack
        self._calm_epochs = self._calm_epochs + 1 if calm else 0
        # the hold bridges a smooth attack's small errors; a calm fix that the GPS stepped
        # into (the spoofer letting go, the receiver back on the truth) has nothing to bridge
        if self._calm_epochs >= policy.hold_clear_epochs or (calm and stepped):
            self.epoch_attack = AttackType.NONE
        return self.epoch_attack

    def update(self, ev: Evidence) -> AlarmStep:
        """Hold, raise or clear the alarm for one fix."""
        if ev.horizons is None:  # the per-epoch verdict, with its hold, is the alarm
            return AlarmStep(AlarmState.CALM if ev.attack is AttackType.NONE
                             else AlarmState.RAISED, AttackType.NONE, False)
        anomalous = ev.attack is not AttackType.NONE
        held, jump, raised = self._hold_step(ev, anomalous)
        if self._steps is None:
            held = self._await_confirmation(ev, anomalous)
        result = ev.horizons(jump)
        if self.alarm is AttackType.NONE:
            step = self._raise(ev, result, held, raised, anomalous)
            if step.state is AlarmState.UNVERIFIED and self._rebuilt(result):
                self.unverified = False
                return replace(step, state=AlarmState.CALM)
            return step
        cleared = self._clear(ev, result, anomalous)
        return AlarmStep(self.state, self.alarm, False, result, cleared=cleared)

    def _rebuilt(self, result: ConsistencyResult) -> bool:
        """Every horizon judged on fixes since the re-anchor: the check vouches again."""
        return bool(result.horizons) and len(result.horizons) >= self.policy.horizons

    def _raise(self, ev: Evidence, result: ConsistencyResult, held: bool,
               raised: AttackType, anomalous: bool) -> AlarmStep:
        per_epoch = anomalous and not held
        if raised is not AttackType.NONE:
            self.alarm, self._by_horizons = raised, False
            track_from = None
        elif per_epoch or result.alarm:
            self.alarm = ev.attack if per_epoch else horizon_type(
                result, ev.gps_speed_mps, ev.sensor_speed_mps, self.policy.moving_mps)
            self._by_horizons = not per_epoch
            track_from = None if anomalous else result
        else:
            return AlarmStep(AlarmState.PENDING if held else self.state,
                             AttackType.NONE, held, result)
        self._agree_s = self._explained_s = 0.0
        self.unverified = False
        return AlarmStep(self.state, self.alarm, False, result, raised_now=True,
                         track_from=track_from)

    def _clear(self, ev: Evidence, result: ConsistencyResult, anomalous: bool) -> str | None:
        """While raised: refine the type, count the agreement; the reason if it clears."""
        if self._by_horizons and anomalous and ev.attack is not AttackType.SMALL_BIAS:
            # the per-epoch checks see its shape now: an attack the horizons caught early
            self.alarm, self._by_horizons = ev.attack, False
        track = ev.track() if ev.track is not None else None
        if track is None:
            # raised before any trusted track existed (a standstill since the start, or
            # the heading first known just before the onset): nothing can vouch for or
            # against the GPS, so the alarm keeps its onset's exit, the per-epoch hold
            if ev.attack is AttackType.NONE:
                self.alarm = AttackType.NONE
                return ("no dead-reckoned track to check the latched alarm against; the "
                        f"per-epoch checks were calm for {self.policy.hold_clear_epochs} "
                        "epochs")
            return None
        # both must agree: the track (learning reference: a held offset shows) and the
        # slow reference, frozen since the last clean fix (a drift that goes on shows);
        # the odometer's scale is learnt, not frozen: its check must pass outright
        calm = (result.z_score <= self.policy.clear_z and result.along_z_score <= 1.0
                and not anomalous)
        agrees = calm and track.agrees
        # the track's disagreement is all that is left, and its own drift explains it; the
        # CUSUMs count too: a slow drift the learning track follows shows in them alone
        explained = (calm and not agrees and result.score <= self.policy.clear_z
                     and track.residual_m <= track.bound_m)
        self._agree_s = self._agree_s + ev.dt_s if agrees else 0.0
        self._explained_s = self._explained_s + ev.dt_s if explained else 0.0
        if self._explained_s >= self.policy.agree_s - 1e-9:
            self.alarm, self._explained_s, self.unverified = AttackType.NONE, 0.0, True
            return (f"unverified: the dead-reckoned track, {track.age_s:.0f} s old, can no "
                    f"longer tell the gps from its own drift (off by {track.residual_m:.2f} m "
                    f"within its bound {track.bound_m:.2f} m for {self.policy.agree_s:.1f} s; "
                    f"per-epoch checks calm, consistency score {result.score:.2f} of its "
                    "threshold)")
        if self._agree_s < self.policy.agree_s - 1e-9:
            return None
        reason = (f"gps agrees with the dead-reckoned track for {self._agree_s:.1f} s "
                  f"(off by {track.residual_m:.2f} m, tolerance {track.tolerance_m:.2f} m; "
                  f"consistency z {result.z_score:.2f} of its threshold)")
        self.alarm, self._agree_s = AttackType.NONE, 0.0
        return reason

    def _hold_step(self, ev: Evidence, anomalous: bool
                   ) -> tuple[bool, tuple[float, float], AttackType]:
        """A position step that may jump back: whether this fix's anomaly is held back,
        the jump to take off the fix for the horizons, the type of an alarm to raise now."""
        steps = self._steps
        if steps is None or self.alarm is not AttackType.NONE:
            self.forget_steps()
            return False, (0.0, 0.0), AttackType.NONE
        if not steps.holding and not ev.decision.by_motion:
            if self._after_jump_back and anomalous:
                return True, (0.0, 0.0), AttackType.NONE  # the per-epoch hold after it
            self._after_jump_back = False
            return False, (0.0, 0.0), AttackType.NONE
        out = steps.judge(ev.t_s, ev.step_error_en, ev.decision.by_motion, ev.attack)
        self._after_jump_back = out.jumped_back_after_s is not None
        return out.held, out.jump_en, out.raised

    def _await_confirmation(self, ev: Evidence, anomalous: bool) -> bool:
        """Whether this fix's anomaly is held back as an unconfirmed marginal onset: the
        first flagged epoch (no alarm up) scored below ``confirm_score``, and no second
        epoch has been flagged while the per-epoch hold still carries it."""
        if (self.policy.confirm_score <= 0.0 or self.alarm is not AttackType.NONE
                or not anomalous):
            self._unconfirmed = False  # nothing held, or the hold ran out on calm epochs
            return False
        if not ev.decision.anomalous:
            return self._unconfirmed  # the hold bridging calm epochs after the onset
        if self._unconfirmed:
            self._unconfirmed = False  # a second flagged epoch: the anomaly goes on
            return False
        self._unconfirmed = ev.decision.score < self.policy.confirm_score
        return self._unconfirmed

    def forget_steps(self) -> None:
        """A held step means nothing any more (the GPS was lost, an alarm is up)."""
        if self._steps is not None:
            self._steps.reset()
        self._after_jump_back = False

    def drop(self) -> bool:
        """The track is gone (sensors lost, a new GPS frame): forget every held onset and
        drop the alarm; whether one was up."""
        self.forget_steps()
        self._unconfirmed = False
        was = self.alarm is not AttackType.NONE
        self.alarm, self._agree_s, self._explained_s = AttackType.NONE, 0.0, 0.0
        self.unverified = False
        return was
