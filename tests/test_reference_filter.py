"""The references' Kalman filter for a metre-level receiver, the receiver error it is set
from, and the horizons' separate σ for comparisons across a GPS gap."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from gpsguard.core.consistency import (
    ConsistencyCalibration,
    ConsistencyCheck,
    ErrorModel,
    HorizonLimits,
)
from gpsguard.core.detector import Calibration, Detector
from gpsguard.core.monitor import RECOVER_AFTER, Monitor, receiver_learning
from gpsguard.core.reference import OdometryReference, ReferenceConfig
from gpsguard_tools.calibrate_consistency import ConsistencySamples, fit_error_model
from gpsguard_tools.prepare import prepare_drive
from gpsguard_tools.receiver_noise import receiver_error, reference_baseline_m
from gpsguard_tools.synth import synthesize_drive

BASELINE_M = 13.8
FILTERED = ReferenceConfig(learn_baseline_m=BASELINE_M, receiver_noise_m=0.45,
                           receiver_wander_m2_s=0.2)
FIXED = ReferenceConfig(learn_baseline_m=BASELINE_M)


def drive(config: ReferenceConfig, seconds: float, *, heading_offset_rad: float = 0.0,
          scale: float = 1.0, gyro_scale: float = 1.0, turn_every_s: float = 0.0,
          jump: tuple[float, float, float] | None = None,
          seed: int = 0) -> OdometryReference:
    """A car at 10 m/s, fixes every 0.1 s with 0.3 m white noise and a 2 m, 60 s
    Gauss-Markov error (a consumer receiver); the odometer reads ``1/scale`` of the truth,
    the gyro ``gyro_scale`` × the true turn; every ``turn_every_s`` a 90° turn over 5 s,
    alternating left and right. The reference starts with its heading ``heading_offset_rad``
    off. ``jump``: (time s, east m, north m) a fix that jumps once (learnt, unflagged)."""
    rng = np.random.default_rng(seed)
    ref = OdometryReference(config)
    ref.heading_known = True
    ref.heading_rad = heading_offset_rad
    dt, speed = 0.1, 10.0
    heading, pos = 0.0, np.zeros(2)
    markov, alpha = np.zeros(2), math.exp(-dt / 60.0)
    last_fix = pos.copy()
    turn_sign = 1.0
    for k in range(int(seconds / dt)):
        t = k * dt
        rate = 0.0
        if turn_every_s > 0 and t % turn_every_s >= turn_every_s - 5.0:
            rate = turn_sign * math.pi / 2 / 5.0
            if t % turn_every_s >= turn_every_s - dt:
                turn_sign = -turn_sign
        step = speed * dt
        # the reference predicts from the odometer and gyro, before it advances
        body = np.array([[step / scale, 0.0]])
        pred = ref.predict_en(np.zeros(1), body)
        heading += rate * dt
        ref.advance(gyro_scale * rate * dt, dt, False)
        pos = pos + step * np.array([math.cos(heading), math.sin(heading)])
        markov = alpha * markov + rng.normal(0.0, 2.0 * math.sqrt(1 - alpha ** 2), 2)
        fix = pos + markov + rng.normal(0.0, 0.3, 2)
        if jump is not None and abs(t - jump[0]) < dt / 2:
            fix = fix + np.array(jump[1:])
        ref.learn((float(fix[0] - last_fix[0]), float(fix[1] - last_fix[1])), pred, dt)
        last_fix = fix
    ref.true_heading = heading  # type: ignore[attr-defined]
    return ref


def heading_error_deg(ref: OdometryReference) -> float:
    return abs(math.degrees(math.remainder(ref.heading_rad - ref.true_heading,  # type: ignore[attr-defined]
                                           math.tau)))


def test_the_filter_is_off_for_a_cm_level_receiver() -> None:
    assert OdometryReference(ReferenceConfig()).filter is None
    assert OdometryReference(FIXED).filter is None
    assert OdometryReference(FILTERED).filter is not None
    hdd_like = Calibration(0.2, 2.5, 0.05, 0.025, 1000)
    assert Monitor(Detector(hdd_like)).reference.filter is None
    assert receiver_learning(hdd_like) == {"learn_baseline_m": 0.0, "receiver_noise_m": 0.0,
                                           "receiver_wander_m2_s": 0.0}


def test_the_filter_learns_heading_and_scale_from_a_noisy_receiver_better_than_fixed_gains(
        ) -> None:
    kw = dict(heading_offset_rad=math.radians(2.0), scale=1.03, seconds=600.0)
    filtered = [drive(FILTERED, seed=s, **kw) for s in range(3)]  # type: ignore[arg-type]
    fixed = [drive(FIXED, seed=s, **kw) for s in range(3)]  # type: ignore[arg-type]
    for ref in filtered:
        assert heading_error_deg(ref) < 1.0  # the filter's own σ is 0.64°
        assert ref.scale == pytest.approx(1.03, abs=0.006)
        assert abs(math.degrees(ref.bias_rps)) < 0.02
    assert max(heading_error_deg(r) for r in filtered) < max(heading_error_deg(r) for r in fixed)
    assert max(abs(math.degrees(r.bias_rps)) for r in filtered) < max(
        abs(math.degrees(r.bias_rps)) for r in fixed)


def test_the_filter_learns_the_gyro_scale_from_turns() -> None:
    ref = drive(FILTERED, 900.0, gyro_scale=0.98, turn_every_s=30.0)
    assert ref.yaw_scale == pytest.approx(1 / 0.98, abs=0.005)
    assert heading_error_deg(ref) < 0.5


def test_a_jump_the_filter_cannot_explain_teaches_it_nothing() -> None:
    quiet = drive(FILTERED, 300.0)
    jumped = drive(FILTERED, 300.0, jump=(299.95, 8.0, 8.0))
    assert jumped.heading_rad == pytest.approx(quiet.heading_rad, abs=1e-9)
    assert jumped.scale == pytest.approx(quiet.scale, abs=1e-9)


def test_a_heading_initialised_far_off_is_started_again_not_locked_out() -> None:
    # 30° off (a heading initialised across a multipath jump): the gate rejects every
    # course as a jump, so without the restart the filter never learns it
    kw = dict(heading_offset_rad=math.radians(30.0), seconds=60.0)
    locked = [drive(FILTERED, seed=s, **kw) for s in range(3)]  # type: ignore[arg-type]
    recovering = replace(FILTERED, recover_after=RECOVER_AFTER)
    restarted = [drive(recovering, seed=s, **kw) for s in range(3)]  # type: ignore[arg-type]
    assert min(heading_error_deg(r) for r in locked) > 20.0
    assert max(heading_error_deg(r) for r in restarted) < 1.0
    # the monitor's own reference restarts; a single jump is still only rejected
    assert Monitor(Detector(Calibration(2.8, 27.0, 0.55, 0.31, 50_000, reference_noise_m=0.45))
                   ).reference.config.recover_after == RECOVER_AFTER
    quiet = drive(recovering, 300.0)
    jumped = drive(recovering, 300.0, jump=(299.95, 8.0, 8.0))
    assert jumped.heading_rad == pytest.approx(quiet.heading_rad, abs=1e-9)


def test_receiver_error_from_standstill_fixes() -> None:
    consumer = prepare_drive(synthesize_drive(seed=7, minutes=6.0, profile="consumer"))
    noise, wander = receiver_error([consumer])
    white = consumer_white_sigma(7)
    assert noise == pytest.approx(math.sqrt(2.0) * white, rel=0.25)
    assert wander > 0.01
    rtk = prepare_drive(synthesize_drive(seed=7, minutes=6.0, profile="hdd-like"))
    noise_rtk, wander_rtk = receiver_error([rtk])
    assert noise_rtk < 0.1 and wander_rtk < 0.01


def test_receiver_error_at_1_hz_pairs_fixes_not_epochs() -> None:
    # a 1 Hz receiver has a fix every tenth epoch: its standstill noise and wander are
    # measured between consecutive fixes, not consecutive epochs (which never both have one)
    phone = prepare_drive(synthesize_drive(seed=7, minutes=6.0, profile="phone"))
    noise, wander = receiver_error([phone])
    assert 0.05 < noise < 5.0
    assert wander > 0.05  # its error wanders over tens of seconds
    assert reference_baseline_m([phone]) > 0.0  # a metre-level receiver, not a cm-level one


def consumer_white_sigma(seed: int) -> float:
    d = synthesize_drive(seed=seed, minutes=6.0, profile="consumer")
    return float(d.metadata["sensor_errors"]["gps"]["white_sigma_m"])


GAP_LIMITS = ConsistencyCalibration(
    ErrorModel(gps_noise_m=0.5, distance_sigma=0.01, bias_sigma_rps=0.0,
               track_distance_sigma=0.02, gap_sigma_factor=3.0),
    (HorizonLimits(10.0, 3.0, 2.0, 30.0),))


@pytest.mark.parametrize("moving", [True, False])
def test_a_comparison_across_a_gps_gap_gets_the_gap_sigma(moving: bool) -> None:
    """So does one with a fix from the ``gap_settle_s`` after a gap driven through (the
    slow reference's heading is still off from the tunnel), but not after a standstill."""
    check = ConsistencyCheck(GAP_LIMITS)
    settle_s = check.config.gap_settle_s
    check.reference.heading_known = True
    check._warm_s = 1e9  # past the warm-up
    t, east = 0.0, 0.0
    results = []
    for k in range(1, 1000):
        t = 0.1 * k
        tunnel = 200 <= k < 400  # a 20 s gap, driven through or standing
        speed = 10.0 if moving or not 190 <= k < 410 else 0.0
        east += speed * 0.1
        check.advance(check.reference, np.zeros(1), np.array([[speed * 0.1, 0.0]]), 0.0, 0.1,
                      speed == 0.0, (speed * 0.1, 0.0))
        if tunnel:
            continue
        res = check.judge(t, east, 0.0, max_gap_s=2.0)
        results.append((k, res))
        check.on_fix(t, east, 0.0, True, True, 2.0)
    gap_end_s = 40.0
    before = [r for k, r in results if 150 <= k < 200]
    across = [r for k, r in results if 400 <= k < 500]
    settling = [r for k, r in results if gap_end_s + 12.0 <= 0.1 * k < gap_end_s + settle_s]
    later = [r for k, r in results if 0.1 * k >= gap_end_s + settle_s + 12.0]
    assert all(not h.across_gap for r in before for h in r.horizons)
    assert across and all(h.across_gap for r in across for h in r.horizons)
    assert settling and all(h.across_gap == moving for r in settling for h in r.horizons)
    assert later and all(not h.across_gap for r in later for h in r.horizons)
    h = across[0].horizons[0]
    regular = GAP_LIMITS.model.sigma_m(h.distance_m, h.lever_m_s, h.age_s)
    assert h.sigma_m == pytest.approx(3.0 * regular)
    h = settling[0].horizons[0]
    regular = GAP_LIMITS.model.sigma_m(h.distance_m, h.lever_m_s, h.age_s)
    assert h.sigma_m == pytest.approx((3.0 if moving else 1.0) * regular)


def test_the_error_model_is_fitted_without_the_gaps_which_set_their_own_factor() -> None:
    rng = np.random.default_rng(1)
    n = 4000
    d = rng.uniform(50.0, 800.0, n)
    r = np.abs(rng.normal(0.0, 1.0, n)) * np.hypot(0.5, 0.01 * d)
    gaps = np.zeros(n, dtype=bool)
    gaps[:40] = True
    r_gap = r.copy()
    r_gap[gaps] *= 4.0  # a tunnel's dead reckoning is four times as far off

    def samples(keep: np.ndarray, res: np.ndarray, across: np.ndarray) -> ConsistencySamples:
        m = int(keep.sum())
        return ConsistencySamples("s", np.full(m, 10.0), res[keep], d[keep], np.zeros(m),
                                  np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2)),
                                  np.full(m, 10.0), across[keep])

    every = np.ones(n, dtype=bool)
    without = fit_error_model([samples(~gaps, r, gaps)], 0.1, ())
    with_gaps = fit_error_model([samples(every, r_gap, gaps)], 0.1, ())
    assert with_gaps.distance_sigma == pytest.approx(without.distance_sigma)
    assert with_gaps.gps_noise_m == pytest.approx(without.gps_noise_m)
    assert with_gaps.gap_sigma_factor > 1.5
    assert fit_error_model([samples(every, r, np.zeros(n, dtype=bool))], 0.1,
                           ()).gap_sigma_factor == 1.0
