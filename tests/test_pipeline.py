"""The detection pipeline end to end: heading bias, clean drives, and a short evaluate run."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gpsguard.artifacts import bundled_path, load_calibration, load_consistency, load_model
from gpsguard.cli import main
from gpsguard.core.detector import Detector
from gpsguard.core.monitor import GPSGUARD, Monitor
from gpsguard.core.motion import FrontEndConfig
from gpsguard.core.reference import OdometryReference, ReferenceConfig
from gpsguard_tools.drive import Drive
from gpsguard_tools.prepare import epoch_fixes, predict_bodies, prepare_drive, run_monitor
from gpsguard_tools.synth import synthesize_drive

BIAS_DPS = 0.3


def drive_with_yaw_bias(seed: int, minutes: float, bias_dps: float) -> Drive:
    """A synthetic drive whose gyro reads ``bias_dps`` (deg/s, HDD sign) when standing."""
    drive = synthesize_drive(seed, minutes)
    speed_at_yaw = np.interp(drive.yaw_t_s, drive.speed_t_s, drive.speed_kmh)
    standing = drive.yaw_rate_dps_cw[speed_at_yaw == 0.0].mean()
    return replace(drive, yaw_rate_dps_cw=drive.yaw_rate_dps_cw + (bias_dps - standing))


def flagged_epochs(drive: Drive, front_end: FrontEndConfig | None = None,
                   reference: ReferenceConfig | None = None) -> int:
    model = load_model(bundled_path("model.npz"))
    calibration = load_calibration(bundled_path("calibration.json"), model)
    prepared = prepare_drive(drive, front_end)
    monitor = Monitor(Detector(calibration), OdometryReference(reference), GPSGUARD,
                      load_consistency(bundled_path("calibration.json"), model))
    fixes = epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m)
    run = run_monitor(monitor, prepared, predict_bodies(prepared, model), fixes)
    return int(run.alarmed.sum())


@pytest.fixture(scope="module")
def biased_drive() -> Drive:
    return drive_with_yaw_bias(seed=31, minutes=30.0, bias_dps=BIAS_DPS)


@pytest.mark.slow
def test_thirty_minutes_with_a_03_dps_gyro_bias_raise_no_false_alarm(biased_drive: Drive) -> None:
    assert flagged_epochs(biased_drive) == 0


@pytest.mark.slow
def test_without_the_heading_reference_the_same_drive_false_alarms(biased_drive: Drive) -> None:
    # the control: integrated yaw alone drifts 540 degrees in 30 minutes
    frozen = ReferenceConfig(heading_gain=0.0, bias_gain=0.0, scale_gain=0.0)
    assert flagged_epochs(biased_drive, FrontEndConfig(bias_gain=0.0), frozen) > 100


def test_short_end_to_end_evaluate_writes_the_report(tmp_path: Path) -> None:
    sessions = tmp_path / "sessions"
    assert main(["synth", "--out", str(sessions), "--sessions", "1", "--minutes", "4",
                 "--seed", "7", "--quiet"]) == 0
    out = tmp_path / "report"
    assert main(["evaluate", str(sessions), "--repeats", "1", "--jobs", "1", "--report-dir",
                 str(out), "--quiet", "--attacks", "turn-by-turn", "stop", "small-bias"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["profile"] == "hdd-like"
    assert set(report["detectors"]) == {"gpsguard", "gpsguard-epoch", "paper", "static-only",
                                        "dead-reckoning", "chi2-gate"}
    for row in report["detectors"].values():
        for attack, entry in row.items():
            if entry["runs"]:
                for metric in ("accuracy", "sensitivity", "specificity", "auc"):
                    assert 0.0 <= entry[metric]["mean"] <= 1.0, (attack, metric)
    small_bias = report["detectors"]["gpsguard"]["small-bias"]
    assert small_bias["runs"] == 1 and small_bias["sensitivity"]["mean"] > 0.95
    assert len(small_bias["alarm_delay_s"]["sorted"]) == 1  # every run's alarm delay
    # the held offset after the ramp: the latched alarm stays, the per-epoch one does not
    assert small_bias["offset_sensitivity"]["mean"] > 0.95
    assert report["detectors"]["gpsguard-epoch"]["small-bias"]["offset_sensitivity"]["mean"] < 0.5
    assert report["clean"]["gpsguard"]["false_alarms"] == 0
    # and on how much: every 100 Hz fix read, one per 0.1 s epoch placed, nearly all judged
    (fixes,) = report["fixes"].values()
    assert fixes["placed"] + fixes["dropped"]["decimated"] == fixes["read"]
    assert fixes["judged"] >= 0.99 * fixes["placed"]
    assert (out / "report.md").read_text().startswith("# Evaluation")
    assert f"Fixes judged (gpsguard row): {fixes['judged']:,} of {fixes['read']:,}" in (
        out / "report.md").read_text()
    assert (out / "roc.png").stat().st_size > 10_000


def test_one_window_is_rotated_as_the_array_path_rotates_it() -> None:
    rng = np.random.default_rng(5)
    ref = OdometryReference(ReferenceConfig())
    for _ in range(2000):
        ref.heading_rad, ref.scale = rng.uniform(-np.pi, np.pi), rng.uniform(0.95, 1.05)
        heading = rng.uniform(-0.5, 0.5, 1)
        body = rng.uniform(-3.0, 3.0, (1, 2))
        one = ref.predict_en(heading, body)
        # the same window as the first of two, the second contributing nothing
        two = ref.predict_en(np.array([heading[0], 0.0]), np.vstack([body, [[0.0, 0.0]]]))
        assert one == pytest.approx(two, abs=1e-12)


def test_one_window_front_end_is_the_array_front_end() -> None:
    from gpsguard.core.motion import MotionFrontEnd, _motion_from_samples

    rng = np.random.default_rng(9)
    fast, slow = MotionFrontEnd(), MotionFrontEnd()
    for i in range(3000):
        standing = i % 7 == 0
        speed = np.zeros(10) if standing else rng.uniform(0.0, 35.0, 10)
        yaw = rng.normal(0.0, 0.2, 10) * rng.choice([1e-3, 1.0, 3.0])
        got = fast.process(speed, yaw)
        # the array path, with the same bias learning
        if standing:
            slow._learn_bias(float(yaw.mean()))
            want = _motion_from_samples(speed, np.zeros(10), True)
        else:
            want = _motion_from_samples(speed, yaw - slow.gyro_bias_rps, False)
        assert fast.gyro_bias_rps == pytest.approx(slow.gyro_bias_rps, rel=1e-12, abs=1e-15)
        assert got.stationary == want.stationary and got.duration_s == want.duration_s
        np.testing.assert_allclose(got.features, want.features, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(got.window_heading_rad, want.window_heading_rad)
        assert got.heading_change_rad == pytest.approx(want.heading_change_rad, rel=1e-12,
                                                       abs=1e-15)
        assert got.speed_mps == pytest.approx(want.speed_mps, rel=1e-12, abs=1e-15)


def test_the_monitor_factory_builds_each_mode_and_refuses_an_unknown_one() -> None:
    from gpsguard.core.build import MODES, build_monitor, paper_calibration

    model = load_model(bundled_path("model.npz"))
    calibration = load_calibration(bundled_path("calibration.json"), model)
    consistency = load_consistency(bundled_path("calibration.json"), model)
    built = {mode: build_monitor(calibration, mode, consistency) for mode in MODES}
    assert built["gpsguard"].consistency is not None
    assert built["observing"].consistency is not None
    assert all(built[m].consistency is None for m in ("gpsguard-epoch", "static-only", "paper"))
    assert not built["static-only"].detector.adaptive
    assert built["paper"].detector.paper_types
    assert paper_calibration(calibration).step_revert_s == 0.0
    with pytest.raises(ValueError, match="needs the calibration's 'consistency' section"):
        build_monitor(calibration, "gpsguard")
    with pytest.raises(ValueError, match="unknown monitor mode 'latched'"):
        build_monitor(calibration, "latched")
