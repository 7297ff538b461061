"""Calibration: static thresholds and the adaptive detector's starting state, from clean drives.

The paper sets each static threshold to the largest error seen on clean data. That fits
the calibration drives themselves: the next clean drive exceeds it somewhere, and each
excess is a false alarm. So the thresholds get a margin measured by leave-one-session-out:
for each calibration session, how far its largest error exceeds the largest error of the
*other* sessions. The margin is 10 % above the worst such ratio, and never below 1.2:

    threshold = max(1.2, 1.1 · max_i(max_err_i / max_{j≠i} max_err_j)) · max_err

μ0, σ0 and n0 come from feeding every clean displacement error through Algorithm 1's own
recursion from an empty state (n0 is the number of epochs used).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.detector import AdaptiveDbscan, Calibration
from gpsguard.core.predictor import Predictor
from gpsguard_tools.calibrate_consistency import (
    ConsistencySamples,
    observing_calibration,
)
from gpsguard_tools.prepare import PreparedDrive, epoch_fixes, monitor_verdicts, predict_bodies
from gpsguard_tools.train import observing_monitor

MIN_MARGIN = 1.2
MARGIN_SAFETY = 1.1
EPSILON_SIGMAS = 5.0


@dataclass
class CleanErrors:
    """Per-epoch errors of one clean drive, as the monitor saw them."""

    session: str
    displacement_m: NDArray[np.float64]
    speed_mps: NDArray[np.float64]
    stationary_gps_m: NDArray[np.float64]
    """GPS displacement components (east and north) of standstill epochs."""
    standstill_offset_m: NDArray[np.float64]
    """Drift of the fixes from the standstill anchor, over standing epochs past settling."""
    standstill_motion_m: NDArray[np.float64]
    """Motion of the fixes over the standstill motion window, where it was judged."""
    consistency: ConsistencySamples


def clean_errors(drive: PreparedDrive, predictor: Predictor) -> CleanErrors:
    """Run an observing monitor over a clean drive and keep its errors."""
    monitor = observing_monitor(observing_calibration())
    fixes = epoch_fixes(drive, drive.gps_east_m, drive.gps_north_m)
    disp: list[float] = []
    speed: list[float] = []
    still: list[float] = []
    offsets: list[float] = []
    moved: list[float] = []
    horizon: list[tuple[float, float, float, float]] = []
    judged: list[tuple[float, float, float, float, float]] = []
    for _, motion, verdict in monitor_verdicts(monitor, drive, predict_bodies(drive, predictor),
                                               fixes):
        disp.append(verdict.displacement_error_m)
        speed.append(verdict.speed_error_mps)
        if verdict.heading_known:
            judged.append((verdict.t_s, *verdict.gps_en, *verdict.predicted_en))
        if monitor.last_consistency is not None:
            horizon += [(h.horizon_s, h.residual_m, h.distance_m, h.lever_m_s)
                        for h in monitor.last_consistency.horizons]
        if motion.stationary:
            still.extend(verdict.gps_en)
            if verdict.standstill_offset_m > 0.0:
                offsets.append(verdict.standstill_offset_m)
            if verdict.standstill_motion_m > 0.0:
                moved.append(verdict.standstill_motion_m)
    h = np.asarray(horizon, dtype=float).reshape(-1, 4)
    j = np.asarray(judged, dtype=float).reshape(-1, 5)
    samples = ConsistencySamples(drive.name, h[:, 0], h[:, 1], h[:, 2], h[:, 3], j[:, 0],
                                 j[:, 1:3], j[:, 3:5])
    return CleanErrors(drive.name, np.asarray(disp), np.asarray(speed), np.asarray(still),
                       np.asarray(offsets), np.asarray(moved), samples)


def loso_margin(per_session_max: Sequence[float]) -> float:
    """The leave-one-session-out margin described in the module docstring."""
    if len(per_session_max) < 2:
        return MIN_MARGIN
    worst = 0.0
    for i, value in enumerate(per_session_max):
        others = max(v for j, v in enumerate(per_session_max) if j != i)
        worst = max(worst, value / others if others > 0 else math.inf)
    return max(MIN_MARGIN, MARGIN_SAFETY * worst)


def calibrate(errors: Sequence[CleanErrors], predictor: Predictor) -> dict[str, Any]:
    """The calibration section for one predictor."""
    disp = np.concatenate([e.displacement_m for e in errors])
    if disp.size < 2:
        raise ValueError("calibration needs at least two compared epochs of clean driving")
    disp_max = [float(e.displacement_m.max()) for e in errors if e.displacement_m.size]
    speed_max = [float(e.speed_mps.max()) for e in errors if e.speed_mps.size]
    still_max = [float(e.standstill_offset_m.max()) for e in errors if e.standstill_offset_m.size]
    margin_d, margin_s = loso_margin(disp_max), loso_margin(speed_max)
    margin_still = loso_margin(still_max)
    moved_max = [float(e.standstill_motion_m.max()) for e in errors if e.standstill_motion_m.size]
    margin_moved = loso_margin(moved_max)
    dbscan = AdaptiveDbscan(0.0, 0.0, 0, EPSILON_SIGMAS)
    for x in disp:
        dbscan.learn(float(x))
    n, mu, sigma = dbscan.state()
    cal = Calibration(
        displacement_threshold_m=margin_d * max(disp_max),
        speed_threshold_mps=margin_s * max(speed_max),
        mu0_m=mu, sigma0_m=sigma, n0=n, epsilon_sigmas=EPSILON_SIGMAS,
        standstill_threshold_m=margin_still * max(still_max) if still_max else math.inf,
        standstill_motion_threshold_m=margin_moved * max(moved_max) if moved_max else math.inf)
    return {
        **{k: v for k, v in cal.__dict__.items() if math.isfinite(v)},
        "predictor_identity": getattr(predictor, "identity", predictor.name),
        "max_displacement_error_m": max(disp_max),
        "max_speed_error_mps": max(speed_max),
        "margin_displacement": margin_d,
        "margin_speed": margin_s,
        "max_standstill_offset_m": max(still_max) if still_max else None,
        "margin_standstill": margin_still,
        "max_standstill_motion_m": max(moved_max) if moved_max else None,
        "margin_standstill_motion": margin_moved,
        "per_session_max_displacement_m": dict(zip([e.session for e in errors], disp_max,
                                                   strict=True)),
        "p99_displacement_error_m": float(np.percentile(disp, 99)),
        "p999_displacement_error_m": float(np.percentile(disp, 99.9)),
        "epochs_used": int(disp.size),
    }


def consistency(errors: Sequence[CleanErrors], noise_m: float) -> dict[str, Any]:
    """The calibration's ``consistency`` section (see ``calibrate_consistency``)."""
    from gpsguard.core.consistency import ConsistencyCalibration
    from gpsguard_tools.calibrate_consistency import (
        consistency_section,
        fit_error_model,
        horizon_limits,
    )

    samples = [e.consistency for e in errors]
    model = fit_error_model(samples, noise_m)
    cal = ConsistencyCalibration(model, horizon_limits(samples, model, loso_margin))
    return consistency_section(cal, samples)


def gps_noise_m(errors: Sequence[CleanErrors]) -> float:
    """Per-axis GPS position noise σ, from standstill displacements (σ_disp / √2)."""
    still = np.concatenate([e.stationary_gps_m for e in errors])
    return float(np.std(still) / math.sqrt(2.0)) if still.size > 10 else 0.05
