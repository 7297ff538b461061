"""clean_alarms: each stretch of alarmed verdicts is one alarm, with its length, its raiser
and how it ended — an alarm still up at the drive's end is not lost."""

from __future__ import annotations

from dataclasses import replace

from gpsguard.core.alarm import AlarmState
from gpsguard.core.detector import AttackType
from gpsguard.core.monitor import Verdict
from gpsguard_tools.clean_alarms import session_alarms

CALM = Verdict(0.0, AttackType.NONE, 0.1, 0.01, 0.0, 0.2, 0.0, False, 10.0, 10.0, (1.0, 0.0),
               (1.0, 0.0), True)


def _at(t_s: float, **changes: object) -> Verdict:
    return replace(CALM, t_s=t_s, **changes)  # type: ignore[arg-type]


def test_each_alarmed_stretch_is_one_alarm_and_one_open_at_the_end_is_kept() -> None:
    verdicts = [
        _at(0.1),
        # raised by a horizon, latched for 2 s, cleared with a reason
        _at(0.2, latched=AttackType.SMALL_BIAS, consistency_test="cusum",
            consistency_horizon_s=60.0, alarm_state=AlarmState.RAISED),
        _at(2.2, latched=AttackType.SMALL_BIAS, alarm_state=AlarmState.RAISED),
        _at(2.3, cleared="gps agrees with the dead-reckoned track"),
        # a held step is no alarm
        _at(3.0, attack=AttackType.TURN_BY_TURN, step_held=True),
        # raised by the per-epoch checks, still up when the drive ends
        _at(5.0, attack=AttackType.TURN_BY_TURN),
        _at(9.0, latched=AttackType.TURN_BY_TURN),
    ]
    alarms = session_alarms("s", verdicts, t0_s=0.0)
    assert [(a.onset_s, round(a.duration_s, 6), a.attack) for a in alarms] == [
        (0.2, 2.1, "small_bias"), (5.0, 4.0, "turn_by_turn")]
    assert alarms[0].raised_by == "the 60 s horizon's cusum test"
    assert alarms[0].ended == "gps agrees with the dead-reckoned track"
    assert alarms[1].raised_by == "the per-epoch checks"
    assert alarms[1].ended == "drive ended"
