"""The standstill motion check and the end of the alarm hold at a snap-back (core/monitor.py)."""

from __future__ import annotations

import math

import numpy as np

from gpsguard.core.detector import AttackType, Calibration, Detector
from gpsguard.core.monitor import GPSGUARD_EPOCH, GpsFix, Monitor, Verdict
from gpsguard.core.motion import EpochMotion, MotionFrontEnd
from gpsguard.core.predictor import DeadReckoningPredictor

EPOCH_S = 0.1
# the bundled hdd-like calibration's figures (standstill anchor 0.605 m, motion 0.154 m)
CAL = Calibration(displacement_threshold_m=0.227, speed_threshold_mps=2.58, mu0_m=0.046,
                  sigma0_m=0.0248, n0=59985, standstill_threshold_m=0.605,
                  standstill_motion_threshold_m=0.154)


def epoch(front_end: MotionFrontEnd, speed_mps: float) -> EpochMotion:
    return front_end.process(np.full(10, speed_mps), np.zeros(10))


def run(monitor: Monitor, speeds_mps: list[float], east_m: list[float],
        every: int = 1, north: list[float] | None = None) -> list[Verdict | None]:
    """Feed epochs with the given speedometer speeds and GPS east positions (a fix every
    ``every`` epochs), with a seeded 1.5 cm GPS noise on both axes."""
    rng = np.random.default_rng(7)
    front_end = MotionFrontEnd()
    dr = DeadReckoningPredictor()
    out: list[Verdict | None] = []
    for k, (v, e) in enumerate(zip(speeds_mps, east_m, strict=True)):
        motion = epoch(front_end, v)
        noise = rng.normal(0.0, 0.015, 2)
        n = north[k] if north is not None else 0.0
        fix = GpsFix((k + 1) * EPOCH_S, e + noise[0], n + noise[1]) if k % every == 0 else None
        out.append(monitor.update(motion, dr.predict_body(motion.features), fix))
    return out


def fake_drive_off(still_s: float, accel_mps2: float, target_mps: float,
                   total_s: float) -> list[float]:
    """East positions: standing, then a stop attack's cosine ramp (docs/attacks.md)."""
    ramp_s = math.pi * target_mps / (2.0 * accel_mps2)
    out = []
    for k in range(round(total_s / EPOCH_S)):
        tau = min(max((k + 1) * EPOCH_S - still_s, 0.0), ramp_s)
        out.append(target_mps * (tau / 2.0 - ramp_s / (2.0 * math.pi)
                                 * math.sin(math.pi * tau / ramp_s)))
    return out


def first_flag_s(verdicts: list[Verdict | None]) -> float | None:
    return next((v.t_s for v in verdicts if v is not None and v.anomalous), None)


def test_a_slow_fake_drive_off_is_flagged_before_it_leaves_the_anchor_radius() -> None:
    # 2 m/s² towards 6 m/s: 0.22·τ³ m, so 0.605 m (the anchor check) only after 1.40 s and
    # 0.227 m per epoch (the displacement check) after 1.85 s; over 0.5 s it has moved
    # 0.154 m at about 1.05 s
    onset_s = 5.0
    east = fake_drive_off(onset_s, 2.0, 6.0, onset_s + 3.0)
    verdicts = run(Monitor(Detector(CAL), config=GPSGUARD_EPOCH), [0.0] * len(east), east)
    flagged = first_flag_s(verdicts)
    assert flagged is not None
    assert 0.8 <= flagged - onset_s <= 1.2
    first = next(v for v in verdicts if v is not None and v.anomalous)
    assert first.attack is AttackType.STOP
    assert first.standstill_motion_m > CAL.standstill_motion_threshold_m
    assert first.standstill_offset_m < CAL.standstill_threshold_m
    # once the displacement checks join in (no jump: a smooth ramp) the anchor is kept,
    # and the alarm does not flicker off until the end
    later = [v for v in verdicts if v is not None and v.t_s >= flagged]
    assert all(v.anomalous for v in later)
    assert max(v.displacement_error_m for v in later) > CAL.displacement_threshold_m


def test_a_crawl_below_the_speedometer_cut_off_raises_nothing() -> None:
    # wheel-speed sensors read 0 below about 1 km/h: a standing car may creep at 0.2 m/s
    # (0.1 m per 0.5 s window, under 0.154 m), here for 2.5 s, 0.5 m in all
    east = [0.0] * 50 + [0.2 * EPOCH_S * (k + 1) for k in range(25)] + [0.5] * 20
    verdicts = run(Monitor(Detector(CAL), config=GPSGUARD_EPOCH), [0.0] * len(east), east)
    assert first_flag_s(verdicts) is None
    assert max(v.standstill_motion_m for v in verdicts if v is not None) > 0.08


def test_the_motion_check_needs_a_fix_every_epoch() -> None:
    # a 1 Hz receiver: fixes 1 s apart are no 0.5 s window; the anchor check still runs
    east = [0.0] * 100
    verdicts = run(Monitor(Detector(CAL), config=GPSGUARD_EPOCH), [0.0] * 100, east, every=10)
    judged = [v for v in verdicts if v is not None]
    assert judged and all(v.standstill_motion_m == 0.0 for v in judged)
    assert any(v.standstill_offset_m > 0.0 for v in judged)


def test_a_calm_fix_right_after_a_step_ends_the_hold_at_once() -> None:
    # driving east at 10 m/s; at epoch 40 the GPS steps 2 m ahead (a spoofer letting go,
    # the receiver snapping back), and every later displacement is right again
    east = [1.0 * (k + 1) + (2.0 if k >= 40 else 0.0) for k in range(60)]
    verdicts = run(Monitor(Detector(CAL), config=GPSGUARD_EPOCH), [10.0] * 60, east)
    flagged = [k for k, v in enumerate(verdicts) if v is not None and v.anomalous]
    assert flagged == [40]


def test_after_a_smooth_disagreement_the_hold_still_bridges_three_calm_epochs() -> None:
    # the GPS runs 0.3 m per epoch ahead (score ~1.3, no step) for 5 epochs, then agrees:
    # the hold keeps the alarm for the 2 calm epochs that follow, as before
    east, pos = [], 0.0
    for k in range(60):
        pos += 1.3 if 40 <= k < 45 else 1.0
        east.append(pos)
    verdicts = run(Monitor(Detector(CAL), config=GPSGUARD_EPOCH), [10.0] * 60, east)
    flagged = [k for k, v in enumerate(verdicts) if v is not None and v.anomalous]
    assert flagged == list(range(40, 47))


def test_a_turn_held_while_the_car_crawls_too_slowly_to_show_it_stays_flagged() -> None:
    # 10 m/s east; from epoch 40 the GPS track turns 60° away; from epoch 45 the car brakes
    # at 3 m/s² to a 0.5 m/s crawl (5 cm per epoch: the 60° turn is then 5 cm off, under
    # every threshold, and would have cleared the old hold after 3 epochs)
    turn = math.radians(60.0)
    speeds = [10.0] * 45 + [max(0.5, 10.0 - 0.3 * (k + 1)) for k in range(45)]
    east, north, e, n = [], [], 0.0, 0.0
    for k, v in enumerate(speeds):
        step = v * EPOCH_S
        e += step * (math.cos(turn) if k >= 40 else 1.0)
        n += step * (math.sin(turn) if k >= 40 else 0.0)
        east.append(e)
        north.append(n)
    verdicts = run(Monitor(Detector(CAL), config=GPSGUARD_EPOCH), speeds, east, north=north)
    flagged = [k for k, v in enumerate(verdicts) if v is not None and v.anomalous]
    assert flagged == list(range(40, 90))
    crawl = [v for v in verdicts[80:] if v is not None]
    assert crawl and all(v.displacement_error_m < 0.1 for v in crawl)


def test_a_displacement_check_firing_without_a_jump_keeps_the_motion_window() -> None:
    # a standing car whose GPS moves off at 1.5 m/s: 15 cm per epoch, around the adaptive
    # check's limit, which the noise crosses now and then. Each crossing makes the anchor
    # settle again, but there was no jump (a car can do 0 → 1.5 m/s in 0.1 s no more than
    # its GPS can), so the motion window stays and every epoch from the first flag is flagged
    east = [0.0] * 50 + [0.15 * (k + 1) for k in range(40)]
    verdicts = run(Monitor(Detector(CAL), config=GPSGUARD_EPOCH), [0.0] * 90, east)
    flagged = [k for k, v in enumerate(verdicts) if v is not None and v.anomalous]
    assert flagged == list(range(flagged[0], 90)) and flagged[0] <= 56
    moved = [k for k, v in enumerate(verdicts)
             if v is not None and max(v.deviation_m / v.epsilon_m,
                                      v.displacement_error_m / CAL.displacement_threshold_m) > 1]
    assert moved and all(verdicts[k + 1].standstill_motion_m > 0.0  # type: ignore[union-attr]
                         for k in moved if k + 1 < 90)


def test_a_held_offset_at_a_standstill_is_flagged_only_while_it_moves() -> None:
    # the GPS of a standing car steps 0.25 m per epoch for 2 s (5 m, a biased ramp under
    # 3 x the threshold per step), then holds the offset: the displacements are right again,
    # and the flags stop within the motion window (0.5 s + 3 fixes) instead of lasting as
    # long as the standstill
    east = [0.0] * 50 + [0.25 * min(k + 1, 20) for k in range(60)]
    verdicts = run(Monitor(Detector(CAL), config=GPSGUARD_EPOCH), [0.0] * 110, east)
    flagged = [k for k, v in enumerate(verdicts) if v is not None and v.anomalous]
    assert flagged[0] <= 51 and max(flagged) <= 69 + 8
