"""What the monitor says per GPS fix (``Verdict``), and the fix it is given (``GpsFix``).

The per-epoch judgement (``attack``, the paper's sense) is kept apart from the alarm
(``alarm``: the per-epoch verdict or the alarm machine's latch, ``core.alarm``).
"""

from __future__ import annotations

from dataclasses import dataclass

from gpsguard.core.alarm import AlarmState
from gpsguard.core.detector import AttackType


@dataclass(frozen=True)
class GpsFix:
    """A valid GPS position at the epoch's end, in the monitor's local east/north frame."""

    t_s: float
    east_m: float
    north_m: float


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
    """Set on the fix that cleared a latched alarm, or left it for ``unverified`` (the
    track too old to tell the GPS from its own drift; ``alarm_state`` says which): why."""
    step_held: bool = False
    """The alarm is held back (see ``Monitor``): a position step that may be a multipath
    jump, or a marginal first anomaly awaiting a second flagged epoch. The per-epoch
    verdict stands, but it raises no alarm unless the step stays or the anomaly goes on."""
    alarm_state: AlarmState = AlarmState.CALM
    """The alarm's state (``core.alarm``) after this fix."""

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
