"""Position quantization carried into the error model (issue 18, item 2): a receiver on a
1e-4° grid gets σ = q/√12 per fix in every check judged in σ and the grid's bound on every
calibrated extreme; an unquantized one is judged exactly as before; what the calibration's
own drives held is not added twice; and the daemon, from its first fixes, builds the same
error model as the offline tools do from the session."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gpsguard.artifacts import bundled_artifacts, load_calibration, load_consistency, load_model
from gpsguard.core.build import build_monitor
from gpsguard.core.monitor import Monitor
from gpsguard.core.quantum import PositionQuantum
from gpsguard.quantization import METRES_PER_DEG, fixes_quantum
from gpsguard_tools.commands.calibrate import quantum_metadata, quantum_seen
from gpsguard_tools.prepare import epoch_fixes, monitor_verdicts, predict_bodies, prepare_drive
from gpsguard_tools.synth import as_logged, synthesize_drive

SEED = 4127
QUANTUM_DEG = 1e-4


def phone_monitors() -> tuple[Monitor, Monitor]:
    """(unquantized, on the drive's 1e-4° grid) gpsguard monitors on the bundled phone files."""
    model_path, calibration_path = bundled_artifacts("phone")
    model = load_model(model_path)
    cal, consistency = load_calibration(calibration_path, model), load_consistency(
        calibration_path, model)
    drive = as_logged(synthesize_drive(SEED, 1.0, "phone"), None, QUANTUM_DEG)
    quantum = prepare_drive(drive).quantum
    assert quantum is not None
    return (build_monitor(cal, "gpsguard", consistency),
            build_monitor(cal, "gpsguard", consistency, quantum))


def test_a_quantized_drive_carries_q2_over_12_per_fix_and_its_bound_on_the_extremes() -> None:
    plain, quantized = phone_monitors()
    drive = as_logged(synthesize_drive(SEED, 1.0, "phone"), None, QUANTUM_DEG)
    q = prepare_drive(drive).quantum
    assert q is not None
    lat = float(np.median(drive.lat_deg))
    assert q.north_m == pytest.approx(METRES_PER_DEG * QUANTUM_DEG, rel=1e-3)
    assert q.east_m == pytest.approx(q.north_m * math.cos(math.radians(lat)), rel=1e-6)
    assert q.fix_interval_s == pytest.approx(1.0)
    fix_var = q.north_m ** 2 / 12.0  # the coarser axis
    assert plain.consistency is not None and quantized.consistency is not None
    before, after = plain.consistency.calibration, quantized.consistency.calibration
    assert after.model.gps_noise_m ** 2 == pytest.approx(before.model.gps_noise_m ** 2 + fix_var)
    assert after.odometer is not None and before.odometer is not None
    assert after.odometer.noise_m ** 2 == pytest.approx(before.odometer.noise_m ** 2
                                                        + 2.0 * fix_var)
    c0, c1 = plain.detector.calibration, quantized.detector.calibration
    assert c1.reference_noise_m ** 2 == pytest.approx(c0.reference_noise_m ** 2 + 2.0 * fix_var)
    bound = math.hypot(q.north_m, q.east_m)
    assert c1.displacement_threshold_m == pytest.approx(c0.displacement_threshold_m + bound)
    assert c1.speed_threshold_mps == pytest.approx(c0.speed_threshold_mps + bound / 1.0)
    # the adaptive check starts from the mean and σ of the quantized error's length: what the
    # grid adds to them, drawn here (seeded) for a Gaussian clean error of the same moments
    rng = np.random.default_rng(7)
    n = 400_000
    clean = rng.normal(0.0, math.sqrt((c0.mu0_m ** 2 + c0.sigma0_m ** 2) / 2.0), (n, 2))
    grid = np.column_stack([q.north_m * (rng.random(n) - rng.random(n)),
                            q.east_m * (rng.random(n) - rng.random(n))])
    length, length0 = np.hypot(*(clean + grid).T), np.hypot(*clean.T)
    assert c1.mu0_m == pytest.approx(c0.mu0_m + length.mean() - length0.mean(), rel=0.03)
    assert c1.sigma0_m == pytest.approx(math.sqrt(c0.sigma0_m ** 2 + length.var()
                                                  - length0.var()), rel=0.03)
    # the filter the learning reference runs is given the wider receiver error too
    assert quantized.reference.config.receiver_noise_m == c1.reference_noise_m


def test_one_quantum_step_of_a_standing_car_is_no_jump() -> None:
    plain, quantized = phone_monitors()
    step_m = METRES_PER_DEG * QUANTUM_DEG
    # the step test: a displacement jumping by JUMP_SCORE × the threshold; a quantum is far below
    assert quantized.alarm.policy.step_tolerance_m > step_m
    assert plain.alarm.policy.step_tolerance_m < step_m


def test_an_unquantized_drive_is_judged_bit_for_bit_as_before() -> None:
    model_path, calibration_path = bundled_artifacts("phone")
    model = load_model(model_path)
    cal, consistency = load_calibration(calibration_path, model), load_consistency(
        calibration_path, model)
    prepared = prepare_drive(synthesize_drive(SEED, 2.0, "phone"))
    assert prepared.quantum is None
    bodies = predict_bodies(prepared, model)
    fixes = epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m)
    before = [v for _, _, v in monitor_verdicts(build_monitor(cal, "gpsguard", consistency),
                                                prepared, bodies, fixes)]
    after = [v for _, _, v in monitor_verdicts(
        build_monitor(cal, "gpsguard", consistency, prepared.quantum), prepared, bodies, fixes)]
    assert len(before) > 100 and before == after


def test_nmea_minute_decimals_are_not_carried() -> None:
    lat = 48.2 + np.arange(40) * 1.3e-4 + np.sin(np.arange(40)) * 1e-5
    lon = 16.37 + np.arange(40) * 1.7e-4
    steps, quantum = fixes_quantum(np.round(lat * 600_000) / 600_000,
                                   np.round(lon * 600_000) / 600_000, np.arange(40.0))
    assert steps.lat is not None and steps.lat.minutes  # 1e-4′: 0.19 m, the format's resolution
    assert quantum is None


def test_the_calibrations_own_grid_is_not_counted_twice() -> None:
    model_path, calibration_path = bundled_artifacts("phone")
    model = load_model(model_path)
    cal, consistency = load_calibration(calibration_path, model), load_consistency(
        calibration_path, model)
    quantum = PositionQuantum(11.1, 7.4, 1.0)
    seen = dataclasses.replace(cal, quantum_north_m=11.1, quantum_east_m=7.4)
    plain = build_monitor(seen, "gpsguard", consistency)
    same = build_monitor(seen, "gpsguard", consistency, quantum)
    assert same.detector.calibration == plain.detector.calibration
    assert same.consistency is not None and plain.consistency is not None
    assert same.consistency.calibration == plain.consistency.calibration
    # the same 1e-4° grid a few km further north: its metres east differ a little
    nearby = build_monitor(seen, "gpsguard", consistency, PositionQuantum(11.1, 7.41, 1.0))
    assert nearby.detector.calibration == plain.detector.calibration
    # a coarser receiver adds only what lies beyond: √(q² − q_cal²) per axis
    coarser = build_monitor(seen, "gpsguard", consistency, PositionQuantum(22.2, 7.4, 1.0))
    assert coarser.consistency is not None
    extra = (22.2 ** 2 - 11.1 ** 2) / 12.0
    assert coarser.consistency.calibration.model.gps_noise_m ** 2 == pytest.approx(
        consistency.model.gps_noise_m ** 2 + extra)


def test_calibrate_records_the_grid_its_drives_held() -> None:
    quantized = [prepare_drive(as_logged(synthesize_drive(SEED + i, 1.0, "phone"), None,
                                         QUANTUM_DEG)) for i in range(2)]
    seen = quantum_seen(quantized)
    assert seen["quantum_north_m"] == pytest.approx(METRES_PER_DEG * QUANTUM_DEG)
    assert 0.0 < seen["quantum_east_m"] < seen["quantum_north_m"]
    assert quantum_metadata(quantized, seen)["sessions"][quantized[0].name] is not None
    # a drive on no grid holds none: an unquantized calibration is written as before
    assert quantum_seen([*quantized, prepare_drive(synthesize_drive(SEED, 1.0, "phone"))]) == {}
