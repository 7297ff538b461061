"""Multi-horizon consistency and alarm latching: drifts the per-epoch checks cannot see."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from gpsguard.artifacts import (
    CalibrationFileError,
    bundled_artifacts,
    bundled_path,
    consistency_from_dict,
    load_calibration,
    load_consistency,
    load_model,
)
from gpsguard.core.alarm import AlarmState
from gpsguard.core.consistency import (
    ConsistencyCalibration,
    ConsistencyCheck,
    ConsistencyConfig,
    ErrorModel,
    HorizonLimits,
    LatchedTrack,
)
from gpsguard.core.detector import AttackType, Calibration, Detector
from gpsguard.core.monitor import GPSGUARD_EPOCH, GPSGUARD_LATCHED, GpsFix, Monitor, Verdict
from gpsguard.core.motion import MotionFrontEnd
from gpsguard.core.predictor import DeadReckoningPredictor
from gpsguard_tools import attacks
from gpsguard_tools.evaluate import attack_track
from gpsguard_tools.prepare import PreparedDrive, epoch_fixes, monitor_verdicts, predict_bodies, prepare_drive
from gpsguard_tools.synth import synthesize_drive

SPEED_MPS = 10.0
LIMITS = ConsistencyCalibration(
    ErrorModel(gps_noise_m=0.05, distance_sigma=0.002, bias_sigma_rps=1e-4,
               track_distance_sigma=0.002),
    (HorizonLimits(1.0, 4.0, 1.0, 20.0), HorizonLimits(10.0, 4.0, 1.0, 20.0),
     HorizonLimits(60.0, 4.0, 1.0, 20.0)))
WIDE = Calibration(displacement_threshold_m=5.0, speed_threshold_mps=5.0, mu0_m=0.0,
                   sigma0_m=1.0, n0=1000)
"""Per-epoch thresholds no 0.1 s drift step reaches: only the consistency check can fire."""


def straight_drive(monitor: Monitor, seconds: float,
                   offset: Callable[[float], tuple[float, float]],
                   stand_s: float = 0.0, speedometer: float = 1.0) -> list[Verdict]:
    """East at 10 m/s on a perfect GPS plus ``offset(t)``; one verdict per 0.1 s epoch.
    ``stand_s``: the car stands that long from the start of the drive (no heading known);
    ``speedometer``: it reads this many times the true speed."""
    fe, dr = MotionFrontEnd(), DeadReckoningPredictor()
    moving, standing = np.full(10, SPEED_MPS * speedometer), np.zeros(10)
    yaw = np.zeros(10)
    verdicts = []
    for k in range(1, int(seconds * 10) + 1):
        t = 0.1 * k
        motion = fe.process(standing if t <= stand_s else moving, yaw)
        oe, on = offset(t)
        v = monitor.update(motion, dr.predict_body(motion.features),
                           GpsFix(t, SPEED_MPS * max(0.0, t - stand_s) + oe, on))
        if v is not None:
            verdicts.append(v)
    return verdicts


def latched_monitor() -> Monitor:
    return Monitor(Detector(WIDE), config=GPSGUARD_LATCHED, consistency=LIMITS)


def test_a_clean_drive_stays_quiet_and_the_check_needs_its_calibration() -> None:
    verdicts = straight_drive(latched_monitor(), 120.0, lambda t: (0.0, 0.0))
    assert not any(v.alarm for v in verdicts)
    assert max(v.consistency_score for v in verdicts) < 0.1
    with pytest.raises(ValueError, match="consistency"):
        Monitor(Detector(WIDE), config=GPSGUARD_LATCHED)


def test_a_slow_sideways_drift_is_caught_and_stays_latched() -> None:
    onset = 90.0
    drift = lambda t: (0.0, 0.3 * max(0.0, t - onset))  # noqa: E731  0.3 m/s north
    monitor = latched_monitor()
    verdicts = straight_drive(monitor, 200.0, drift)
    first = next(v for v in verdicts if v.alarm)
    assert onset < first.t_s < onset + 15.0
    assert not any(v.anomalous for v in verdicts)  # no single epoch disagrees
    # latched for 20 s at least: later the frozen slow reference's expected error
    # (σ_b · L grows with time squared) catches up with a drift this slow; it is caught again
    held = [v for v in verdicts if first.t_s <= v.t_s <= first.t_s + 20.0]
    assert all(v.latched is AttackType.SMALL_BIAS for v in held)
    assert any(v.alarm for v in verdicts if v.t_s > first.t_s + 40.0)
    # the slow reference had not turned to follow the drift (atan(0.3 / 10) = 1.7 degrees)
    until_alarm = latched_monitor()
    straight_drive(until_alarm, first.t_s, drift)
    assert until_alarm.consistency is not None
    assert abs(math.degrees(until_alarm.consistency.reference.heading_rad)) < 0.5
    # the per-epoch monitor never sees it
    epoch_only = Monitor(Detector(WIDE), config=GPSGUARD_EPOCH)
    assert not any(v.alarm for v in straight_drive(epoch_only, 200.0, drift))


def test_the_latch_clears_when_the_gps_comes_back_and_says_why() -> None:
    def spoof(t: float) -> tuple[float, float]:
        # 20 m north from t = 60 to 80 s, in 1 s: the receiver then re-locks
        return (0.0, 20.0 * min(1.0, t - 60.0)) if 60.0 < t <= 80.0 else (0.0, 0.0)

    monitor = Monitor(Detector(WIDE), config=GPSGUARD_LATCHED, consistency=LIMITS)
    verdicts = straight_drive(monitor, 120.0, spoof)
    alarmed = [v for v in verdicts if v.alarm]
    assert alarmed and 60.0 < alarmed[0].t_s < 62.0
    # held through the attack, cleared agree_s (3 s) after the GPS came back
    assert all(v.alarm for v in verdicts if alarmed[0].t_s <= v.t_s <= 80.0)
    (cleared,) = [v for v in verdicts if v.cleared]
    assert 82.9 <= cleared.t_s <= 84.0
    assert cleared.cleared is not None and "agrees with the dead-reckoned track" in cleared.cleared
    assert not any(v.alarm for v in verdicts if v.t_s >= cleared.t_s)


def test_lost_sensors_drop_the_latch_with_a_reason() -> None:
    monitor = latched_monitor()
    straight_drive(monitor, 100.0, lambda t: (0.0, 0.5 * max(0.0, t - 70.0)))
    assert monitor.latched is not AttackType.NONE
    monitor.sensors_lost()
    assert monitor.latched is AttackType.NONE
    assert "sensors lost" in (monitor.take_clear_reason() or "")
    assert monitor.take_clear_reason() is None


def test_the_check_compares_with_the_fix_one_horizon_back() -> None:
    check = ConsistencyCheck(LIMITS, ConsistencyConfig(warmup_s=0.0))
    check.reference.heading_known = True  # at rest, heading east
    assert check.judge(0.0, 0.0, 0.0).horizons == ()
    check.on_fix(0.0, 0.0, 0.0, clean=True, trusted=True, max_gap_s=2.0)
    result = check.judge(0.5, 3.0, 4.0)
    assert result.horizons == ()  # nothing a full second old yet
    result = check.judge(1.0, 3.0, 4.0)  # no motion was dead-reckoned
    (one,) = result.horizons
    assert one.horizon_s == 1.0 and one.residual_m == pytest.approx(5.0)
    assert one.z == pytest.approx(5.0 / math.sqrt(2 * 0.05 ** 2))
    assert result.alarm and result.horizon_s == 1.0


@pytest.fixture(scope="module")
def drive() -> PreparedDrive:
    return prepare_drive(synthesize_drive(11, 8.0))


def bundled_monitor() -> Monitor:
    path = bundled_path("calibration.json")
    model = load_model(bundled_path("model.npz"))
    return Monitor(Detector(load_calibration(path, model)), config=GPSGUARD_LATCHED,
                   consistency=load_consistency(path, model))


def run(drive: PreparedDrive, spec: attacks.AttackSpec | None) -> list[Verdict]:
    oe = on = np.zeros(drive.gps_t_s.size)
    if spec is not None:
        oe, on = attacks.offsets(spec, drive.gps_t_s, drive.gps_east_m, drive.gps_north_m)
    fixes = epoch_fixes(drive, drive.gps_east_m + oe, drive.gps_north_m + on)
    bodies = predict_bodies(drive, load_model(bundled_path("model.npz")))
    return [v for _, _, v in monitor_verdicts(bundled_monitor(), drive, bodies, fixes)]


def test_bundled_calibration_on_a_synthetic_drive(drive: PreparedDrive) -> None:
    assert not any(v.alarm for v in run(drive, None))
    track = attack_track(drive)
    spec = attacks.draw_attack("slow-drift", track, np.random.default_rng(2), drift_mps=0.5)
    assert spec is not None
    verdicts = run(drive, spec)
    first = next(v for v in verdicts if v.alarm and v.t_s > spec.onset_s)
    assert first.t_s - spec.onset_s <= 30.0
    held = attacks.draw_attack("small-bias", track, np.random.default_rng(3))
    assert held is not None
    after = [v for v in run(drive, held) if v.t_s > held.end_s]
    assert after and sum(v.alarm for v in after) >= 0.95 * len(after)


def test_a_bad_consistency_section_is_a_clear_error(tmp_path: Path) -> None:
    document = json.loads(bundled_path("calibration.json").read_text())
    good = document["predictors"]["mlp"]["consistency"]
    assert consistency_from_dict(good, "x").horizons[0].horizon_s == 10.0
    for key, value, message in (("gps_noise_m", 0.0, "gps_noise_m: must be positive"),
                                ("distance_sigma", -1.0, "distance_sigma: must be at least 0"),
                                ("bias_sigma_rps", "a", "bias_sigma_rps: must be a finite"),
                                ("horizons", [], "horizons: must be a non-empty list")):
        with pytest.raises(CalibrationFileError, match=message):
            consistency_from_dict({**good, key: value}, "x")
    backwards = {**good, "horizons": list(reversed(good["horizons"]))}
    with pytest.raises(CalibrationFileError, match="horizon_s must increase"):
        consistency_from_dict(backwards, "x")
    del document["predictors"]["dead-reckoning"]["consistency"]
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(document))
    with pytest.raises(CalibrationFileError, match="consistency: missing"):
        load_consistency(path, DeadReckoningPredictor())


def test_the_daemon_state_follows_the_latch_and_says_why_it_cleared() -> None:
    from gpsguard.frames import DaemonState
    from gpsguard.runtime.events import StateTracker

    def spoof(t: float) -> tuple[float, float]:
        return (0.0, 20.0 * min(1.0, t - 60.0)) if 60.0 < t <= 80.0 else (0.0, 0.0)

    tracker = StateTracker(gps_stale_s=2.0)
    transitions: list[tuple[str, float, str | None]] = []
    for v in straight_drive(latched_monitor(), 100.0, spoof):
        tracker.on_fix(v.t_s)
        tracker.on_epoch(v.t_s, can_stale=False)
        step = tracker.on_verdict(v, f"e{len(transitions)}")
        if step is not None:
            transitions.append((step[0], v.t_s, step[1].clear_reason))
        if 65.0 < v.t_s <= 80.0:  # per-epoch calm, still latched: STATUS says spoofing
            assert not v.anomalous and tracker.state is DaemonState.SPOOFING
    (onset, clear) = transitions
    assert onset[0] == "onset" and 60.0 < onset[1] < 62.0
    assert clear[0] == "clear" and clear[1] > 80.0
    assert clear[2] is not None and clear[2].startswith("gps agrees with the dead-reckoned track")


def test_a_latch_raised_before_any_heading_is_known_clears_when_the_per_epoch_checks_calm() -> None:
    """A fake drive-off while the car stands at the start of a drive, then the GPS snaps back
    and the car drives away: with no heading at the latch there is no track to dead-reckon, so
    the latch must not outlive the per-epoch hold (it used to stay up to the end of the drive)."""
    from gpsguard.artifacts import bundled_path, gpsguard_monitor, load_model
    from gpsguard_tools.drive import Drive
    from gpsguard_tools.prepare import run_monitor
    from gpsguard_tools.replay_cli import attacked_track

    drive = synthesize_drive(31, 1.0)
    onset = float(drive.speed_t_s[0]) + 14.0
    spec = attacks.AttackSpec("stop", onset, ramp_s=1.0, hold_s=2.5, magnitude=5.0)
    track = attacked_track(drive, [spec], 10.0)
    prepared = prepare_drive(Drive(drive.name, drive.speed_t_s, drive.speed_kmh, drive.yaw_t_s,
                                   drive.yaw_rate_dps_cw, track.t_s, track.lat_deg, track.lon_deg))
    model = load_model(bundled_path("model.npz"))
    monitor = gpsguard_monitor(bundled_path("calibration.json"), model)
    run = run_monitor(monitor, prepared, predict_bodies(prepared, model),
                      epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m))
    alarmed_t = prepared.epoch_t_s[run.alarmed]
    assert alarmed_t.size and alarmed_t.min() < onset + 1.0  # the attack is caught
    assert alarmed_t.max() < onset + 1.0 + 2.5 + 1.0  # and the alarm ends with it


@pytest.mark.parametrize("after_heading_s, stays_raised", [(0.1, False), (0.2, True)],
                         ids=["raised before any track: clears", "raised with a track: stays"])
def test_an_alarm_raised_before_any_track_keeps_the_per_epoch_exit(
        after_heading_s: float, stays_raised: bool) -> None:
    """The car pulls away from a standstill and the GPS jumps 8 m north and stays there.
    Onset on the fix after the heading is first known: no clean fix had a heading, so there
    is no track, and the alarm ends with the per-epoch hold (it used to stay up to the end of
    the drive). One fix later a track exists, and it holds the offset's alarm."""
    calm = straight_drive(latched_monitor(), 10.0, lambda t: (0.0, 0.0), stand_s=5.0)
    onset = next(v.t_s for v in calm if v.heading_known) + after_heading_s
    monitor = latched_monitor()
    verdicts = straight_drive(monitor, 60.0,
                              lambda t: (0.0, 8.0) if t >= onset - 1e-6 else (0.0, 0.0),
                              stand_s=5.0)
    alarmed = [v.t_s for v in verdicts if v.alarm]
    assert alarmed and abs(alarmed[0] - onset) < 1e-6
    assert verdicts[-1].alarm == stays_raised
    if not stays_raised:
        assert alarmed[-1] < onset + 1.0



@pytest.mark.parametrize("profile, seed, onset_s", [("phone", 1013, 269.0),
                                                     ("consumer", 53008, 123.6)])
def test_a_clean_alarm_whose_track_has_drifted_goes_unverified(profile: str, seed: int,
                                                               onset_s: float) -> None:
    """Clean synthetic drives (``gpsguard synth --seed 1`` session 13, phone; ``--seed 53``
    session 8, consumer) on which the horizons raise a false alarm against a track that has
    drifted (the MEMS gyro, the receiver's wander): the GPS never rejoins it, and the alarm
    used to stay raised to the drive's end. The track's own bound covers the disagreement,
    the per-epoch checks are calm: the alarm leaves ``raised`` for ``unverified`` within
    30 s, with the track's age and bound, and the drive ends with no alarm."""
    drive = prepare_drive(synthesize_drive(seed, 10.0, profile))
    model_path, calibration_path = bundled_artifacts(profile)
    model = load_model(model_path)
    monitor = Monitor(Detector(load_calibration(calibration_path, model)),
                      config=GPSGUARD_LATCHED,
                      consistency=load_consistency(calibration_path, model))
    fixes = epoch_fixes(drive, drive.gps_east_m, drive.gps_north_m)
    verdicts = [v for _, _, v in monitor_verdicts(monitor, drive, predict_bodies(drive, model),
                                                  fixes)]
    t0 = drive.t0_s
    onset = next(v for v in verdicts if v.alarm)
    assert onset.t_s - t0 == pytest.approx(onset_s, abs=0.5)
    left = next(v for v in verdicts if v.t_s > onset.t_s and not v.alarm)
    assert left.alarm_state is AlarmState.UNVERIFIED and left.t_s - onset.t_s < 30.0
    assert left.cleared is not None and left.cleared.startswith("unverified")
    assert "dead-reckoned track" in left.cleared and "within its bound" in left.cleared
    assert not any(v.alarm for v in verdicts if v.t_s > left.t_s)
    assert verdicts[-1].alarm_state is AlarmState.CALM


def test_a_held_offset_stays_raised_while_the_track_can_tell_it() -> None:
    """The GPS jumps 8 m north at 60 s and holds it: the track's own bound
    (``LatchedTrack.sigma_m`` × ``clear_sigmas``) stays below the offset for a minute and
    more, and the alarm stays raised all that time, never unverified."""
    monitor = latched_monitor()
    verdicts = straight_drive(monitor, 200.0,
                              lambda t: (0.0, 8.0) if t > 60.0 else (0.0, 0.0))
    onset = next(v for v in verdicts if v.alarm)
    assert 60.0 < onset.t_s < 61.0
    model, sigmas = LIMITS.model, ConsistencyConfig().clear_sigmas

    def bound_m(age_s: float) -> float:  # the straight drive's track: D = v·a, L = v·a²/2
        d, lever = SPEED_MPS * age_s, 0.5 * SPEED_MPS * age_s ** 2
        return sigmas * math.sqrt(model.track_sigma_m(d) ** 2
                                  + (model.bias_sigma_rps * lever) ** 2)

    told = [v for v in verdicts if v.t_s >= onset.t_s and bound_m(v.t_s - 60.0) < 7.0]
    assert told[-1].t_s > onset.t_s + 60.0
    assert all(v.alarm and v.alarm_state in (AlarmState.RAISED, AlarmState.CLEARING)
               for v in told)


def test_the_track_explains_only_what_its_drift_has_grown_past() -> None:
    """``LatchedTrack.agrees``' bound: 0 while the track's start alone explains the residual
    (3 σ of where it started and the fix noise), then 3 σ of its grown error."""
    model, config = LIMITS.model, ConsistencyConfig()
    track = LatchedTrack(0.0, 0.0, base_sigma_m=1.0)
    for _ in range(600):  # 60 s east at 10 m/s
        track.advance((1.0, 0.0), 0.1)
    assert track.age_s == pytest.approx(60.0) and track.lever_m_s == pytest.approx(18000.0)
    start = 3.0 * math.hypot(1.0, model.track_sigma_m(0.0))
    grown = 3.0 * math.sqrt(1.0 + model.track_sigma_m(600.0) ** 2
                            + (model.bias_sigma_rps * 18000.0) ** 2)
    assert track.sigma_m(model) * 3.0 == pytest.approx(grown) and grown > start
    assert track.agrees(600.0, start - 0.1, model, config)[3] == 0.0
    assert track.agrees(600.0, start + 0.1, model, config)[3] == pytest.approx(grown)
