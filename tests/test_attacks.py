"""Attacks: drawn within their documented ranges, labels in the paper's sense and the offset sense."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gpsguard_tools import attacks
from gpsguard_tools.evaluate import attack_track
from gpsguard_tools.prepare import PreparedDrive, epoch_fixes, prepare_drive
from gpsguard_tools.synth import synthesize_drive


@pytest.fixture(scope="module")
def drive() -> PreparedDrive:
    return prepare_drive(synthesize_drive(21, 8.0))


def spoof(drive: PreparedDrive, spec: attacks.AttackSpec) -> attacks.EpochLabels:
    clean = epoch_fixes(drive, drive.gps_east_m, drive.gps_north_m)
    oe, on = attacks.offsets(spec, drive.gps_t_s, drive.gps_east_m, drive.gps_north_m)
    spoofed = epoch_fixes(drive, drive.gps_east_m + oe, drive.gps_north_m + on)
    has = np.array([f is not None for f in clean])
    en = lambda fx: np.array([(f.east_m, f.north_m) if f else (0, 0) for f in fx])  # noqa: E731
    return attacks.epoch_labels(en(clean), en(spoofed), has)


def test_small_bias_steps_141_cm_for_101_epochs_then_holds(drive: PreparedDrive) -> None:
    track = attack_track(drive)
    spec = attacks.draw_attack("small-bias", track, np.random.default_rng(1))
    assert spec is not None
    labels = spoof(drive, spec)
    assert labels.attacked.sum() == attacks.SMALL_BIAS_STEPS
    first = int(np.flatnonzero(labels.attacked)[0])
    assert drive.epoch_t_s[first] == pytest.approx(spec.onset_s + 0.1, abs=1e-6)
    # the offset stays after the ramp: the second label runs to the end of the drive
    assert labels.offset[first:].all() and not labels.offset[:first].any()
    oe, on = attacks.offsets(spec, drive.epoch_t_s, drive.epoch_t_s * 0, drive.epoch_t_s * 0)
    steps = np.hypot(np.diff(oe), np.diff(on))
    assert steps.max() == pytest.approx(math.sqrt(2.0), rel=1e-5)  # unix-time float resolution
    assert np.hypot(oe[-1], on[-1]) == pytest.approx(101 * math.sqrt(2.0))


@pytest.mark.parametrize("kind", ["turn-by-turn", "overshoot"])
def test_moving_attacks_start_on_a_moving_vehicle_and_snap_back(drive: PreparedDrive,
                                                                kind: str) -> None:
    track = attack_track(drive)
    for seed in range(5):
        spec = attacks.draw_attack(kind, track, np.random.default_rng(seed))
        assert spec is not None
        assert 1.0 <= spec.ramp_s <= 3.0 and 5.0 <= spec.hold_s <= 30.0
        k = int(np.searchsorted(drive.epoch_t_s, spec.onset_s))
        assert track.speed_mps[k] >= attacks.MIN_MOVING_MPS
        labels = spoof(drive, spec)
        attacked_t = drive.epoch_t_s[labels.attacked]
        assert attacked_t.min() > spec.onset_s
        assert attacked_t.max() <= spec.end_s + 0.1 + 1e-6  # + the snap-back epoch
        assert not labels.offset[drive.epoch_t_s > spec.end_s + 1e-6].any()
        if kind == "turn-by-turn":
            assert 30.0 <= abs(spec.magnitude) <= 90.0


def test_overshoot_shows_the_vehicle_stopped(drive: PreparedDrive) -> None:
    spec = attacks.draw_attack("overshoot", attack_track(drive), np.random.default_rng(4))
    assert spec is not None
    t = drive.gps_t_s
    oe, on = attacks.offsets(spec, t, drive.gps_east_m, drive.gps_north_m)
    held = (t > spec.onset_s + spec.ramp_s + 0.5) & (t < spec.end_s)
    e, n = drive.gps_east_m + oe, drive.gps_north_m + on
    # the true car drives on; the spoofed fixes stand still but for the receiver's noise
    assert np.hypot(np.ptp(drive.gps_east_m[held]), np.ptp(drive.gps_north_m[held])) > 20.0
    assert np.hypot(np.ptp(e[held]), np.ptp(n[held])) < 0.3


def test_a_standing_car_under_turn_attack_keeps_its_true_fixes(drive: PreparedDrive) -> None:
    track = attack_track(drive)
    spec = attacks.draw_attack("turn-by-turn", track, np.random.default_rng(3))
    assert spec is not None
    still = attacks.still_at(track, drive.gps_t_s)
    oe, on = attacks.offsets(spec, drive.gps_t_s, drive.gps_east_m, drive.gps_north_m, still)
    moved = np.hypot(np.diff(oe), np.diff(on))
    assert np.all(moved[still[1:]] == 0.0)  # no motion, nothing to rotate: noise not spoofed


def test_stop_attack_happens_inside_a_standstill_and_ramps_smoothly(drive: PreparedDrive) -> None:
    track = attack_track(drive)
    spec = attacks.draw_attack("stop", track, np.random.default_rng(2))
    assert spec is not None and 3.0 <= spec.magnitude <= 15.0
    during = (drive.epoch_t_s > spec.onset_s) & (drive.epoch_t_s <= spec.end_s)
    assert np.all(track.speed_mps[during] == 0.0)
    t = np.arange(spec.onset_s, spec.end_s, 0.01)
    oe, on = attacks.offsets(spec, t, t * 0, t * 0)
    speed = np.hypot(np.diff(oe), np.diff(on)) / 0.01
    assert speed[0] < 0.05  # no jump: it starts from rest
    assert np.abs(np.diff(speed)).max() / 0.01 <= 3.0 * 1.01  # acceleration within 1–3 m/s²
    assert speed.max() == pytest.approx(spec.magnitude, rel=0.01)


def test_no_standstill_means_not_applicable_not_a_crash() -> None:
    t = np.arange(0.1, 300.0, 0.1)
    track = attacks.Track(t, np.full(t.size, 20.0), np.zeros(t.size), 0.1)
    assert attacks.draw_attack("stop", track, np.random.default_rng(0)) is None
    assert attacks.draw_attack("turn-by-turn", track, np.random.default_rng(0)) is not None


def test_draws_are_deterministic(drive: PreparedDrive) -> None:
    track = attack_track(drive)
    for kind in attacks.PAPER_ATTACKS:
        a = attacks.draw_attack(kind, track, np.random.default_rng([0, 1, 2]))
        b = attacks.draw_attack(kind, track, np.random.default_rng([0, 1, 2]))
        assert a == b


def test_slow_drift_moves_at_a_constant_rate_then_holds(drive: PreparedDrive) -> None:
    track = attack_track(drive)
    for seed in range(5):
        spec = attacks.draw_attack("slow-drift", track, np.random.default_rng(seed))
        assert spec is not None
        assert 0.1 <= spec.magnitude <= 1.0 and 60.0 <= spec.hold_s <= 300.0
        labels = spoof(drive, spec)
        t = drive.epoch_t_s
        during = (t > spec.onset_s + 1e-6) & (t <= spec.end_s - 1e-6)
        after = t > spec.end_s + 0.1 + 1e-6
        # every epoch of the drift has a displacement 0.1 × rate off; afterwards none
        assert labels.attacked[during].all() and not labels.attacked[after].any()
        assert labels.offset[during | after].all() and not labels.offset[t <= spec.onset_s].any()
        oe, on = attacks.offsets(spec, t, t * 0, t * 0)
        rate = np.hypot(np.diff(oe), np.diff(on))[during[1:]] / 0.1
        assert rate == pytest.approx(spec.magnitude, rel=1e-4)
        assert np.hypot(oe[-1], on[-1]) == pytest.approx(spec.magnitude * spec.hold_s, rel=1e-6)


def test_drift_rate_can_be_fixed_without_changing_the_draw(drive: PreparedDrive) -> None:
    track = attack_track(drive)
    drawn = attacks.draw_attack("slow-drift", track, np.random.default_rng(7))
    fixed = attacks.draw_attack("slow-drift", track, np.random.default_rng(7), drift_mps=0.5)
    assert drawn is not None and fixed is not None
    assert fixed.magnitude == 0.5 and fixed.drift_mps == 0.5
    assert (fixed.onset_s, fixed.hold_s, fixed.direction_rad) == (
        drawn.onset_s, drawn.hold_s, drawn.direction_rad)
    with pytest.raises(ValueError, match="positive"):
        attacks.draw_attack("slow-drift", track, np.random.default_rng(7), drift_mps=0.0)


def test_stealthy_drift_steps_just_under_epsilon(drive: PreparedDrive) -> None:
    track = attack_track(drive)
    with pytest.raises(ValueError, match="epsilon"):
        attacks.draw_attack("stealthy-drift", track, np.random.default_rng(0))
    spec = attacks.draw_attack("stealthy-drift", track, np.random.default_rng(0), epsilon_m=0.12)
    assert spec is not None
    assert spec.magnitude == pytest.approx(attacks.STEALTH_FRACTION * 0.12)
    t = drive.epoch_t_s
    oe, on = attacks.offsets(spec, t, t * 0, t * 0)
    steps = np.hypot(np.diff(oe), np.diff(on))
    assert steps.max() == pytest.approx(0.9 * 0.12, rel=1e-4)
    assert steps.max() < 0.12
    labels = spoof(drive, spec)
    assert labels.offset[t > spec.end_s].all()
