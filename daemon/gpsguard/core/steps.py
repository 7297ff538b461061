"""Position steps that jump back: a consumer receiver's multipath, held back before alarming.

A consumer receiver in a street canyon locks on a reflection for a few seconds: the fix
jumps by metres, then jumps back. Per epoch that is one displacement error of +J and,
seconds later, one of about −J; both are far over the thresholds, and a per-epoch alarm
would fire twice for what the receiver's own error explains. ``StepHold`` holds such a
step back: the first epoch a displacement, speed or adaptive check flags (with no alarm
up) starts a *hold* with jump J = that epoch's error vector (GPS − predicted; before any
heading is known, the length check's error along the GPS displacement — a standing car's
is the displacement itself). Then:

- J then follows the position: every later epoch's error is added to it;
- an epoch flagged with an error that cancels J, or the latest flagged step, ends the
  hold: multipath, no alarm. Cancelling: the step was beyond the clean bound, and
  |e + step| is within it — the clean bound being the smaller of the static displacement
  threshold and the adaptive check's μ0 + ε0 (an error that would pass both checks);
- the ``max_steps``-th flagged epoch that cancels neither raises the alarm (a ramp — a
  turn-by-turn, an overshoot, a small-bias — flags epoch after epoch; a jump with a
  noise spike before or on top of it is two);
- a hold that lasts ``revert_s`` without either is released without an alarm: a single
  step that stays is an offset, and offsets are the consistency horizons' to judge (they
  know the receiver's wandering error), from fixes before the step.

While held the horizons judge the fix less J and no fix is remembered or learnt from.
``revert_s`` is calibrated (``Calibration.step_revert_s``: the longest clean step that
jumped back, with margin); 0 turns holding off (the hdd-like RTK data has no such steps).
The calibration finds the steps by running this same class over the clean errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gpsguard.core.detector import AttackType, Calibration, Errors

MAX_STEPS = 3
"""Flagged epochs that do not cancel the hold, counting the first, that raise the alarm."""


def step_tolerance_m(cal: Calibration) -> float:
    """The clean bound a jump back must return within (the module docstring)."""
    return min(cal.displacement_threshold_m, cal.mu0_m + cal.epsilon_sigmas * cal.sigma0_m)


def step_error_en(e: Errors, heading_known: bool) -> tuple[float, float]:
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


@dataclass(frozen=True)
class StepOutcome:
    """What one fix means for a held step."""

    held: bool
    """This fix's anomaly raises no alarm."""
    jump_en: tuple[float, float] = (0.0, 0.0)
    """The position offset held (m, east/north): the horizons judge the fix less it."""
    raised: AttackType = AttackType.NONE
    """The alarm to raise now (NONE: none)."""
    jumped_back_after_s: float | None = None
    """Set on the fix that cancelled a hold: how long the step lasted (s)."""


@dataclass
class _Hold:
    t_s: float
    offset_en: tuple[float, float]
    """Σ of every error since the onset: the position offset held (m)."""
    last_en: tuple[float, float]
    """The error of the last flagged epoch: the latest step (m)."""
    steps: int = 1


def _cancels(error_en: tuple[float, float], step_en: tuple[float, float],
             tolerance_m: float) -> bool:
    """``error_en`` undoes ``step_en``: a step beyond the tolerance, and back within it."""
    return (math.hypot(*step_en) > tolerance_m
            and math.hypot(error_en[0] + step_en[0], error_en[1] + step_en[1]) <= tolerance_m)


class StepHold:
    """The rule of the module docstring, one ``judge`` per fix: the guard of the alarm's
    ``pending`` state for a receiver whose steps jump back (``core.alarm``)."""

    def __init__(self, revert_s: float, tolerance_m: float, max_steps: int = MAX_STEPS) -> None:
        self.revert_s = revert_s
        self.tolerance_m = tolerance_m
        self.max_steps = max_steps
        self._hold: _Hold | None = None

    @property
    def holding(self) -> bool:
        return self._hold is not None

    def reset(self) -> None:
        """Forget a held step (an alarm is up, the GPS or the sensors were lost)."""
        self._hold = None

    def judge(self, t_s: float, error_en: tuple[float, float], flagged: bool,
              attack: AttackType) -> StepOutcome:
        """``flagged``: a displacement, speed or adaptive check fired on this fix, whose
        per-epoch verdict is an attack of type ``attack``; ``error_en``: GPS − predicted
        displacement (m)."""
        hold = self._hold
        if hold is None:
            if flagged:
                self._hold = _Hold(t_s, error_en, error_en)
                return StepOutcome(True, error_en)
            return StepOutcome(False)
        if flagged:
            # back where it was before the hold, or the latest step undone
            if (_cancels(error_en, hold.offset_en, self.tolerance_m)
                    or _cancels(error_en, hold.last_en, self.tolerance_m)):
                self._hold = None
                return StepOutcome(True, jumped_back_after_s=t_s - hold.t_s)
            hold.steps += 1
            if hold.steps >= self.max_steps:
                self._hold = None
                return StepOutcome(False, raised=attack)
            hold.last_en = error_en
        hold.offset_en = (hold.offset_en[0] + error_en[0], hold.offset_en[1] + error_en[1])
        if not flagged and t_s - hold.t_s > self.revert_s + 1e-9:
            self._hold = None  # it stayed: an offset, for the horizons
            return StepOutcome(False)
        return StepOutcome(True, hold.offset_en)
