"""Consumer-grade GPS: multipath steps held back, summed reference learning, the receiver's
wandering error in the horizons' model, and the bundled consumer model and calibration."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_consistency import straight_drive  # east at 10 m/s (after a standstill), 10 Hz fixes

from gpsguard.artifacts import (
    BUNDLED_PROFILES,
    bundled_artifacts,
    bundled_path,
    consistency_from_dict,
    load_calibration,
    load_consistency,
    load_model,
)
from gpsguard.config import ConfigError, load_config
from gpsguard.core.consistency import ConsistencyCalibration, ErrorModel, HorizonLimits
from gpsguard.core.detector import AttackType, Calibration, Detector
from gpsguard.core.monitor import GPSGUARD_LATCHED, Monitor
from gpsguard.core.reference import OdometryReference, ReferenceConfig
from gpsguard.core.steps import StepHold
from gpsguard_tools.calibrate_consistency import ConsistencySamples, fit_error_model
from gpsguard_tools.commands.evaluate import _profile_of
from gpsguard_tools.evaluate import bundled_profile, default_setup
from gpsguard_tools.hdd import write_drive
from gpsguard_tools.synth import synthesize_drive

CONSUMER = Calibration(displacement_threshold_m=2.8, speed_threshold_mps=27.0, mu0_m=0.55,
                       sigma0_m=0.31, n0=50_000, standstill_threshold_m=9.5,
                       step_revert_s=5.9)
"""Thresholds of the order of the bundled consumer calibration's."""
LIMITS = ConsistencyCalibration(
    ErrorModel(gps_noise_m=0.3, distance_sigma=0.01, bias_sigma_rps=1e-4,
               track_distance_sigma=0.01, markov_sigma_m=1.0, markov_tau_s=60.0),
    (HorizonLimits(10.0, 4.0, 3.6, 30.0), HorizonLimits(60.0, 4.0, 3.6, 30.0)))


def jump(start_s: float, seconds: float, east_m: float, north_m: float
         ) -> Callable[[float], tuple[float, float]]:
    return lambda t: (east_m, north_m) if start_s <= t < start_s + seconds else (0.0, 0.0)


def monitor(cal: Calibration = CONSUMER) -> Monitor:
    return Monitor(Detector(cal), config=GPSGUARD_LATCHED, consistency=LIMITS)


def test_a_multipath_jump_that_jumps_back_raises_no_alarm() -> None:
    verdicts = straight_drive(monitor(), 90.0, jump(60.0, 3.0, 6.0, -5.0))
    assert any(v.anomalous for v in verdicts)  # the per-epoch verdict still says so
    assert not any(v.alarm for v in verdicts)
    assert any(v.step_held for v in verdicts)


def test_without_a_calibrated_jump_back_time_the_same_jump_is_an_alarm() -> None:
    verdicts = straight_drive(monitor(replace(CONSUMER, step_revert_s=0.0)), 90.0,
                              jump(60.0, 3.0, 6.0, -5.0))
    assert any(v.alarm for v in verdicts)


def test_a_small_bias_ramp_and_its_held_offset_stay_an_alarm() -> None:
    # small-bias: 1 m more per axis every epoch for 10 s (under the per-epoch thresholds
    # of a metre-noise receiver), then held: the horizons see it and the alarm stays
    ramp = lambda t: (min(max(0.0, t - 60.0), 10.0) * 10.0,) * 2  # noqa: E731
    verdicts = straight_drive(monitor(), 100.0, ramp)
    first = next(v for v in verdicts if v.alarm)
    assert 60.0 < first.t_s <= 61.0
    assert all(v.alarm for v in verdicts if v.t_s > 61.0)


def test_a_step_that_stays_is_left_to_the_horizons() -> None:
    hold = StepHold(revert_s=5.0, tolerance_m=2.8)
    assert hold.judge(10.0, (8.0, 0.0), True, AttackType.SMALL_BIAS).held
    for k in range(1, 50):
        out = hold.judge(10.0 + 0.1 * k, (0.0, 0.0), False, AttackType.NONE)
        assert out.held and out.jump_en == (8.0, 0.0)
    out = hold.judge(15.1, (0.0, 0.0), False, AttackType.NONE)
    assert not out.held and out.raised is AttackType.NONE and not hold.holding


def test_a_noise_spike_before_a_jump_still_lets_the_jump_back_cancel() -> None:
    hold = StepHold(revert_s=5.0, tolerance_m=2.8)
    hold.judge(1.0, (2.2, 0.5), True, AttackType.SMALL_BIAS)  # one noisy fix…
    hold.judge(1.1, (-2.1, -0.4), False, AttackType.NONE)  # …that came back unflagged
    assert hold.judge(2.0, (0.0, 9.0), True, AttackType.SMALL_BIAS).held  # the jump
    out = hold.judge(4.0, (0.3, -8.8), True, AttackType.SMALL_BIAS)  # and back
    assert out.held and out.jumped_back_after_s == pytest.approx(3.0)
    assert not hold.holding


def test_flagged_epoch_after_epoch_is_a_ramp_and_raises() -> None:
    hold = StepHold(revert_s=5.0, tolerance_m=2.8)
    outs = [hold.judge(1.0 + 0.1 * k, (3.0, 0.0), True, AttackType.TURN_BY_TURN)
            for k in range(3)]
    assert [o.raised for o in outs] == [AttackType.NONE, AttackType.NONE,
                                        AttackType.TURN_BY_TURN]


def test_summed_learning_keeps_the_scale_unbiased_on_a_noisy_receiver() -> None:
    """10 Hz fixes with 0.4 m noise per axis at 10 m/s: epoch by epoch the length of each
    GPS displacement is ~15 % too long on average and the scale runs off; summed over
    20 m it stays true."""
    rng = np.random.default_rng(0)
    scales = {}
    for baseline in (0.0, 20.0):
        ref = OdometryReference(ReferenceConfig(learn_baseline_m=baseline))
        ref.heading_known = True
        noise = rng.normal(0.0, 0.4, size=(3001, 2))
        for k in range(3000):
            gps = (1.0 + noise[k + 1, 0] - noise[k, 0], noise[k + 1, 1] - noise[k, 1])
            ref.learn(gps, ref.predict_en(np.zeros(1), np.array([[1.0, 0.0]])), 0.1)
        scales[baseline] = ref.scale
    assert scales[0.0] > 1.05
    assert abs(scales[20.0] - 1.0) < 0.01


def test_the_wandering_error_grows_with_age_and_saturates() -> None:
    m = LIMITS.model
    assert m.sigma_m(0.0, 0.0, 0.0) == pytest.approx(math.sqrt(2) * 0.3)
    assert m.sigma_m(0.0, 0.0, 10.0) < m.sigma_m(0.0, 0.0, 60.0) < m.sigma_m(0.0, 0.0, 1e6)
    assert m.sigma_m(0.0, 0.0, 1e6) == pytest.approx(math.sqrt(2 * 0.3**2 + 2 * 1.0**2))


def test_the_fit_finds_a_wandering_error_and_old_files_have_none() -> None:
    rng = np.random.default_rng(1)
    ages = np.repeat([10.0, 60.0, 150.0], 2000)
    var = 2 * 0.2**2 + 2 * 2.0**2 * -np.expm1(-ages / 60.0)
    r = np.hypot(*rng.normal(0.0, np.sqrt(var), size=(2, ages.size)))
    zeros = np.zeros(ages.size)
    samples = ConsistencySamples("s", np.minimum(ages, 60.0), r, zeros, zeros, zeros,
                                 np.zeros((0, 2)), np.zeros((0, 2)), ages)
    model = fit_error_model([samples], 0.05)
    assert model.markov_tau_s == 60.0 and model.markov_sigma_m > 1.0
    section = {"gps_noise_m": 1.0, "distance_sigma": 0.0, "bias_sigma_rps": 0.0,
               "track_distance_sigma": 0.0,
               "horizons": [{"horizon_s": 10.0, "z_threshold": 3.0, "cusum_slack": 2.0,
                             "cusum_threshold": 30.0}]}
    assert consistency_from_dict(section, "x").model.markov_sigma_m == 0.0


def test_the_bundled_consumer_model_and_calibration_load_and_fit_each_other() -> None:
    model_path, calibration_path = bundled_artifacts("consumer")
    assert (model_path.name, calibration_path.name) == ("model-consumer.npz",
                                                       "calibration-consumer.json")
    mlp = load_model(model_path)
    cal = load_calibration(calibration_path, mlp)  # checks the model's identity
    load_consistency(calibration_path, mlp)
    assert cal.step_revert_s > 0 and cal.reference_baseline_m > 0
    hdd = load_calibration(bundled_path("calibration.json"), load_model(bundled_path("model.npz")))
    assert hdd.step_revert_s == 0 and hdd.reference_baseline_m == 0


def test_evaluate_picks_the_profiles_bundled_files(tmp_path: Path) -> None:
    write_drive(synthesize_drive(5, 1.0, "consumer"), tmp_path / "consumer-one")
    profile = _profile_of([tmp_path / "consumer-one"])
    assert profile == "consumer"
    setup = default_setup(None, None, 1, 0, profile=bundled_profile(profile))
    assert (setup.model_path, setup.calibration_path) == bundled_artifacts("consumer")
    assert bundled_profile("unknown") == "hdd-like"
    assert default_setup(None, None, 1, 0).model_path == bundled_path("model.npz")
    with pytest.raises(SystemExit, match="several profiles"):
        bundled_profile("consumer,hdd-like")


def test_the_daemon_config_selects_the_consumer_files(tmp_path: Path) -> None:
    base = '[can]\ninterface = "virtual"\nchannel = "vcan0"\n[detector]\n'
    path = tmp_path / "gpsguard.toml"
    path.write_text(base + 'profile = "consumer"\n')
    config = load_config(path)
    assert (config.detector.model, config.detector.calibration) == bundled_artifacts("consumer")
    path.write_text(base + 'profile = "rtk"\n')
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.key == "detector.profile"
    assert set(BUNDLED_PROFILES) == {"hdd-like", "consumer", "phone"}


def test_only_a_step_beyond_the_clean_bound_can_jump_back() -> None:
    """Two small flagged errors in a row are not a jump and its return."""
    hold = StepHold(revert_s=5.0, tolerance_m=2.0)
    hold.judge(1.0, (1.5, 0.0), True, AttackType.SMALL_BIAS)
    out = hold.judge(1.1, (0.2, 0.3), True, AttackType.SMALL_BIAS)
    assert out.jumped_back_after_s is None and hold.holding


@pytest.mark.parametrize("at_s, east_m, north_m", [
    (5.0, 6.0, -5.0),   # at the drive's first standstill
    (10.3, 8.0, 0.0),   # at the drive-off, along the road, the heading not yet known
])
def test_a_multipath_jump_before_the_heading_is_known_raises_no_alarm(
        at_s: float, east_m: float, north_m: float) -> None:
    verdicts = straight_drive(monitor(), 40.0, jump(at_s, 2.0, east_m, north_m), stand_s=10.0)
    flagged = [v for v in verdicts if v.anomalous]
    assert flagged and not flagged[0].heading_known  # the per-epoch verdict still says so
    assert not any(v.alarm for v in verdicts)
    # the control: without the step hold the same jump and its return are alarms
    unheld = straight_drive(monitor(replace(CONSUMER, step_revert_s=0.0)), 40.0,
                            jump(at_s, 2.0, east_m, north_m), stand_s=10.0)
    assert any(v.alarm for v in unheld)


def test_a_fake_drive_off_before_the_heading_is_known_still_alarms() -> None:
    # the GPS accelerates north at 1 m/s² from 5 s while the car stands: a step held
    # back is not undone and the flagged epochs go on (9.4 s, as before steps were held here)
    walk = lambda t: (0.0, 0.5 * max(0.0, t - 5.0) ** 2)  # noqa: E731
    verdicts = straight_drive(monitor(), 12.0, walk, stand_s=30.0)
    first = next(v for v in verdicts if v.alarm)
    assert not first.heading_known and first.t_s < 10.0
    assert all(v.alarm for v in verdicts if v.t_s >= first.t_s)
