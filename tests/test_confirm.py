"""Marginal onsets (``MonitorConfig.confirm_score``): an anomaly that GPS noise can make on
its own alarms only once a second epoch is flagged; an attack goes on and alarms."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from test_consistency import straight_drive  # east at 10 m/s, 10 Hz fixes + an offset

from gpsguard.core.consistency import ConsistencyCalibration, ErrorModel, HorizonLimits
from gpsguard.core.detector import AttackType, Calibration, Detector
from gpsguard.core.monitor import CONFIRM_SCORE, GPSGUARD_LATCHED, Monitor, Verdict

THRESHOLD_M = 0.5
STATIC_ONLY = Calibration(displacement_threshold_m=THRESHOLD_M, speed_threshold_mps=50.0,
                          mu0_m=0.0, sigma0_m=1.0, n0=1000)
"""Only the static displacement threshold can fire: score = error / 0.5 m."""
LOOSE = ConsistencyCalibration(
    ErrorModel(gps_noise_m=1.0, distance_sigma=0.01, bias_sigma_rps=1e-3,
               track_distance_sigma=0.01),
    (HorizonLimits(1.0, 4.0, 1.0, 20.0), HorizonLimits(10.0, 4.0, 1.0, 20.0)))
"""Horizons that decimetres of GPS noise never reach: the per-epoch alarm alone is judged."""


def run(offset: Callable[[float], tuple[float, float]], confirm: float = CONFIRM_SCORE
        ) -> list[Verdict]:
    monitor = Monitor(Detector(STATIC_ONLY, adaptive=False),
                      config=replace(GPSGUARD_LATCHED, confirm_score=confirm), consistency=LOOSE)
    return straight_drive(monitor, 80.0, offset)


def noise_pair(t: float) -> tuple[float, float]:
    """Two fixes off by 0.3 m in opposite directions, as GPS noise puts them: one
    displacement of 0.6 m (score 1.2), the ones either side 0.3 m (calm)."""
    return (0.0, {499: -0.3, 500: 0.3}.get(round(10 * t), 0.0))


def test_a_marginal_anomaly_alone_raises_no_alarm() -> None:
    verdicts = run(noise_pair)
    flagged = [v for v in verdicts if v.anomalous]
    assert flagged and 1.0 < flagged[0].score < CONFIRM_SCORE
    assert flagged[0].step_held  # the verdict stands, the alarm is held back
    assert not any(v.alarm for v in verdicts)
    # without the confirmation the same noise latches an alarm
    assert any(v.alarm for v in run(noise_pair, confirm=0.0))


def test_a_marginal_anomaly_that_goes_on_alarms_at_the_second_epoch() -> None:
    def ramp(t: float) -> tuple[float, float]:
        return (0.0, 0.6 * max(0.0, min(round(10 * t), 520) - 500))  # 0.6 m per epoch

    verdicts = run(ramp)
    first = next(v for v in verdicts if v.anomalous)
    assert first.t_s == 50.1 and not first.alarm
    second = next(v for v in verdicts if v.t_s > first.t_s)
    assert second.alarm and second.latched is not AttackType.NONE


def test_a_clear_anomaly_alarms_at_once() -> None:
    def jump(t: float) -> tuple[float, float]:
        return (0.0, 2.0 * max(0.0, min(round(10 * t), 510) - 500))  # 2 m per epoch: score 4

    first = next(v for v in run(jump) if v.anomalous)
    assert first.alarm and not first.step_held
