"""The detector: Algorithm 1 against a sequence worked by hand, and the static rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gpsguard.core.detector import AdaptiveDbscan, AttackType, Calibration, Detector, Errors


def test_algorithm1_matches_a_sequence_worked_by_hand() -> None:
    # start: n0 = 4, mu0 = 1.0, sigma0 = 0.5  ->  epsilon = 5 * 0.5 = 2.5
    db = AdaptiveDbscan(mu=1.0, sigma=0.5, n=4)
    assert db.epsilon == pytest.approx(2.5)
    # x = 1.5: |1.5 - 1.0| = 0.5 <= 2.5 -> learn: n 5, mu 1.1, M2 0.75 + 0.5*0.4 = 0.95
    assert not db.is_anomaly(1.5)
    db.learn(1.5)
    assert db.state() == pytest.approx((5, 1.1, math.sqrt(0.95 / 4)))
    # x = 4.0: |4.0 - 1.1| = 2.9 > 5 * 0.48734 = 2.4367 -> anomaly, state unchanged
    assert db.epsilon == pytest.approx(2.43670, abs=1e-5)
    assert db.is_anomaly(4.0)
    # x = 0.2: |0.2 - 1.1| = 0.9 -> learn: n 6, mu 0.95, M2 0.95 + 0.9*0.75 = 1.625
    assert not db.is_anomaly(0.2)
    db.learn(0.2)
    assert db.state() == pytest.approx((6, 0.95, math.sqrt(1.625 / 5)))


def test_recursion_from_empty_equals_sample_mean_and_std() -> None:
    x = np.random.default_rng(3).gamma(2.0, 0.02, size=500)
    db = AdaptiveDbscan(0.0, 0.0, 0)
    for v in x:
        db.learn(float(v))
    n, mu, sigma = db.state()
    assert (n, mu, sigma) == pytest.approx((500, x.mean(), x.std(ddof=1)))


CAL = Calibration(displacement_threshold_m=1.79, speed_threshold_mps=2.91, mu0_m=0.3,
                  sigma0_m=0.1, n0=120_000)


def errors(disp: float, gps_speed: float, sensor_speed: float,
           gps: tuple[float, float] = (1.0, 0.0),
           pred: tuple[float, float] = (1.0, 0.0)) -> Errors:
    return Errors(disp, abs(gps_speed - sensor_speed), gps_speed, sensor_speed, gps, pred)


def test_static_rules_as_in_the_paper() -> None:
    det = Detector(CAL, paper_types=True)
    # GPS shows no motion while the speedometer does: overshoot
    assert det.decide(errors(2.0, 0.0, 20.0, gps=(0, 0), pred=(2, 0))).attack is AttackType.OVERSHOOT
    # speedometer at 0 while the GPS moves: stop
    assert det.decide(errors(2.0, 20.0, 0.0, gps=(2, 0), pred=(0, 0))).attack is AttackType.STOP
    # both move, displacements disagree: turn-by-turn
    assert det.decide(errors(2.0, 20.0, 20.0, gps=(0, 2), pred=(2, 0))).attack is \
        AttackType.TURN_BY_TURN


def test_below_static_the_adaptive_detector_flags_small_bias_and_does_not_learn_it() -> None:
    det = Detector(CAL)
    before = det.dbscan.state()
    # a (1 m, 1 m) step on top of a 1 m displacement: 1.41 m, under 1.79 but 11 sigma from mu
    verdict = det.decide(errors(1.41, 10.0, 10.0, gps=(2.0, 1.0), pred=(1.0, 0.0)))
    assert verdict.attack is AttackType.SMALL_BIAS and not verdict.static
    assert det.dbscan.state() == before
    assert verdict.score == pytest.approx((1.41 - 0.3) / 0.5)
    clean = det.decide(errors(0.35, 10.0, 10.0))
    assert clean.attack is AttackType.NONE
    assert det.dbscan.n == 120_001


def test_the_paper_types_every_adaptive_anomaly_as_small_bias() -> None:
    det = Detector(CAL, paper_types=True)
    turned = (math.cos(math.radians(60)), math.sin(math.radians(60)))
    assert det.decide(errors(1.0, 10.0, 10.0, gps=turned, pred=(1, 0))).attack is \
        AttackType.SMALL_BIAS
    # gpsguard names the same epoch by its shape: the GPS turned away at the sensor speed
    assert Detector(CAL).decide(errors(1.0, 10.0, 10.0, gps=turned, pred=(1, 0))).attack is \
        AttackType.TURN_BY_TURN


def test_static_only_never_runs_algorithm1() -> None:
    det = Detector(CAL, adaptive=False)
    assert det.decide(errors(1.41, 10.0, 10.0)).attack is AttackType.NONE
    assert det.dbscan.n == 120_000


def test_gpsguard_typing_tells_a_turn_from_a_biased_step() -> None:
    det = Detector(CAL)
    turned = (2.0 * math.cos(math.radians(60)), 2.0 * math.sin(math.radians(60)))
    assert det.decide(errors(2.0, 20.0, 20.0, gps=turned, pred=(2, 0))).attack is \
        AttackType.TURN_BY_TURN
    # the same turned shape, but at once 4x the static threshold: a sideways step, not a ramp
    sideways = (2.0 * math.cos(math.radians(60)) * 4, 2.0 * math.sin(math.radians(60)) * 4)
    assert det.decide(errors(7.2, 20.0, 20.0, gps=sideways, pred=(8, 0))).attack is \
        AttackType.SMALL_BIAS
    stepped = (2.0 + 1.5, 1.5)
    assert det.decide(errors(math.hypot(1.5, 1.5), 36.0, 20.0, gps=stepped,
                             pred=(2, 0))).attack is AttackType.SMALL_BIAS
    # GPS much slower than the speedometer, same direction: overshoot even before it reads 0
    assert det.decide(errors(1.0, 10.0, 20.0, gps=(1, 0), pred=(2, 0))).attack is \
        AttackType.OVERSHOOT
