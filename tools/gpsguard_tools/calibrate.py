"""Calibration: static thresholds and the adaptive detector's starting state, from clean drives.

The paper sets each static threshold to the largest error seen on clean data. That fits
the calibration drives themselves, but a few minutes of driving see a low estimate of the
largest error of the next hour, and each excess is a false alarm. So each static threshold
(displacement, speed, standstill offset, standstill motion) is set from the tail of its
clean errors instead, where the rate of clusters above it is the target false-alarm rate
per hour of driving with the upper confidence bounds of the tail fit in the number of
clusters seen (``tail_bound``). Any of them raises an alarm, and so does each of the
consistency check's tests (``consistency_limits``, set the same way): each of these
``ALARM_TESTS`` thresholds gets an equal share of the target, so their rates add up to at
most the target. Few minutes, a high threshold; more, one closer to the fitted tail's.
The fit's predicted rate and the minutes a tight bound would need go into the calibration
file's ``metadata`` (not read by the detector).

μ0, σ0 and n0 come from feeding every clean displacement error through Algorithm 1's own
recursion from an empty state (n0 is the number of epochs used).

Position steps that jump back (a consumer receiver's multipath: the fix jumps by metres
for a few seconds, then returns) are not errors of the odometry but of the receiver, and
the latched monitor holds them back (``Monitor``, ``Calibration.step_revert_s``). So the
thresholds are computed without them, found as the monitor would see them: an epoch that
a displacement, speed or adaptive check flags and that a later flagged epoch cancels
within ``STEP_SEARCH_S`` (``core.steps.StepHold`` run over the clean errors).
The thresholds and the steps are recomputed in turn until the set of steps no longer
changes. ``step_revert_s`` = the leave-one-session-out margin × the longest step found
(0, and the file has no such key, when no step is found: the hdd-like RTK data has none).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.build import build_monitor, observing_thresholds
from gpsguard.core.consistency import ConsistencyCalibration
from gpsguard.core.detector import AdaptiveDbscan, AttackType, Calibration
from gpsguard.core.monitor import GpsFix
from gpsguard.core.predictor import Predictor
from gpsguard.core.steps import StepHold, step_tolerance_m
from gpsguard.errors import BadInputError
from gpsguard_tools.calibrate_consistency import (
    HORIZONS_S,
    MARKOV_TAUS_S,
    RECEIVER_SLACK_PERCENTILE,
    ConsistencySamples,
    fit_error_model,
    fit_odometer_model,
    observing_calibration,
)
from gpsguard_tools.consistency_limits import HORIZON_TESTS, consistency_section, horizon_limits
from gpsguard_tools.prepare import (
    PreparedDrive,
    epoch_fixes,
    monitor_verdicts,
    predict_bodies,
)
from gpsguard_tools.tail_bound import fit_tail

MIN_MARGIN = 1.2
MARGIN_SAFETY = 1.1
"""The leave-one-session-out margin of ``step_revert_s``."""
TARGET_PER_HOUR = 1.0
"""Default false alarms per hour of driving the thresholds together are set for."""
STATIC_THRESHOLDS = (("displacement_threshold_m", "displacement_m"),
                     ("speed_threshold_mps", "speed_mps"),
                     ("standstill_threshold_m", "standstill_offset_m"),
                     ("standstill_motion_threshold_m", "standstill_motion_m"))
"""Each static threshold and the ``CleanErrors`` field it bounds."""
ALARM_TESTS = len(STATIC_THRESHOLDS) + len(HORIZONS_S) * len(HORIZON_TESTS)
"""The thresholds any of which raises an alarm: the static ones and each horizon's tests."""
EPSILON_SIGMAS = 5.0
STEP_SEARCH_S = 10.0
"""Longest jump-back looked for: a step that stays longer is an offset for the horizons."""
STEP_ITERATIONS = 20


@dataclass
class CleanErrors:
    """Per-epoch errors of one clean drive, as the monitor saw them."""

    session: str
    displacement_m: NDArray[np.float64]
    speed_mps: NDArray[np.float64]
    stationary_gps_m: NDArray[np.float64]
    """GPS displacement components (east and north) of standstill epochs."""
    standstill_offset_m: NDArray[np.float64]
    """Drift of the fixes from the standstill anchor, per verdict (0 when not standing or
    still settling)."""
    standstill_motion_m: NDArray[np.float64]
    """Motion of the fixes over the standstill motion window, per verdict (0 where it was
    not judged)."""
    consistency: ConsistencySamples
    t_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """Time of each verdict (s)."""
    error_en: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    """(n, 2) GPS − predicted displacement per verdict (NaN while no heading is known)."""
    epoch: NDArray[np.int_] = field(default_factory=lambda: np.zeros(0, dtype=int))
    """The epoch index of each verdict."""


def clean_errors(drive: PreparedDrive, predictor: Predictor,
                 reference_baseline_m: float = 0.0,
                 held: dict[int, tuple[float, float]] | None = None,
                 receiver: tuple[float, float] = (0.0, 0.0)) -> CleanErrors:
    """Run an observing monitor over a clean drive and keep its errors. ``held``: epoch →
    the offset of a position step held there (``step_offsets``), taken off those fixes, as
    the daemon's horizons take it off (the consistency residuals without the multipath).
    ``receiver``: (``reference_noise_m``, ``reference_wander_m2_s``), as ``receiver_error``."""
    monitor = build_monitor(observing_thresholds(reference_baseline_m, receiver), "observing",
                            observing_calibration())
    fixes = epoch_fixes(drive, drive.gps_east_m, drive.gps_north_m)
    for k, (de, dn) in (held or {}).items():
        f = fixes[k]
        if f is not None:
            fixes[k] = GpsFix(f.t_s, f.east_m - de, f.north_m - dn)
    disp: list[float] = []
    speed: list[float] = []
    still: list[float] = []
    offsets: list[float] = []
    moved: list[float] = []
    times: list[float] = []
    epochs: list[int] = []
    err: list[tuple[float, float]] = []
    horizon: list[tuple[float, ...]] = []
    judged: list[tuple[float, float, float, float, float]] = []
    nan = math.nan
    for k, motion, verdict in monitor_verdicts(monitor, drive, predict_bodies(drive, predictor),
                                               fixes):
        epochs.append(k)
        disp.append(verdict.displacement_error_m)
        speed.append(verdict.speed_error_mps)
        times.append(verdict.t_s)
        offsets.append(verdict.standstill_offset_m)
        moved.append(verdict.standstill_motion_m)
        if verdict.heading_known:
            judged.append((verdict.t_s, *verdict.gps_en, *verdict.predicted_en))
            err.append((verdict.gps_en[0] - verdict.predicted_en[0],
                        verdict.gps_en[1] - verdict.predicted_en[1]))
        else:
            err.append((nan, nan))
        if monitor.last_consistency is not None:
            horizon += [(h.horizon_s, h.residual_m, h.distance_m, h.lever_m_s, h.age_s,
                         float(h.across_gap), h.along_residual_m, h.odometer_m, h.learnt_m,
                         verdict.t_s) for h in monitor.last_consistency.horizons]
        if motion.stationary:
            still.extend(verdict.gps_en)
    h = np.asarray(horizon, dtype=float).reshape(-1, 10)
    j = np.asarray(judged, dtype=float).reshape(-1, 5)
    samples = ConsistencySamples(drive.name, h[:, 0], h[:, 1], h[:, 2], h[:, 3], j[:, 0],
                                 j[:, 1:3], j[:, 3:5], h[:, 4], h[:, 5] > 0, h[:, 6], h[:, 7],
                                 h[:, 8], h[:, 9])
    return CleanErrors(drive.name, np.asarray(disp), np.asarray(speed), np.asarray(still),
                       np.asarray(offsets), np.asarray(moved), samples, np.asarray(times),
                       np.asarray(err, dtype=float).reshape(-1, 2), np.asarray(epochs, dtype=int))


def find_steps(e: CleanErrors, cal: Calibration, tolerance_m: float | None = None,
               offsets: dict[int, tuple[float, float]] | None = None) -> list[list[int]]:
    """The position steps that jumped back, as the latched monitor judges them with
    ``cal`` (``core.steps.StepHold``, held up to ``STEP_SEARCH_S``): per step, the indices
    of its flagged verdicts, from the onset to the jump back. ``offsets``, if given, gets
    epoch → the offset held there, for the fixes of those steps."""
    eps = cal.epsilon_sigmas * cal.sigma0_m
    flagged = ((e.displacement_m > cal.displacement_threshold_m)
               | (e.speed_mps > cal.speed_threshold_mps)
               | (np.abs(e.displacement_m - cal.mu0_m) > eps))
    hold = StepHold(STEP_SEARCH_S, tolerance_m or step_tolerance_m(cal))
    steps: list[list[int]] = []
    inside: list[int] = []
    held: dict[int, tuple[float, float]] = {}
    for i in range(e.t_s.size):
        if not np.isfinite(e.error_en[i, 0]):
            hold.reset()
            continue
        was = hold.holding
        out = hold.judge(float(e.t_s[i]), (float(e.error_en[i, 0]), float(e.error_en[i, 1])),
                         bool(flagged[i]), AttackType.NONE)
        if flagged[i]:
            inside = inside + [i] if was else [i]
        if not was:
            held = {}
        if out.held and hold.holding:
            held[int(e.epoch[i])] = out.jump_en
        if out.jumped_back_after_s is not None:
            steps.append(inside)
            if offsets is not None:
                offsets.update(held)
    return steps


def step_offsets(e: CleanErrors, section: dict[str, Any]) -> dict[int, tuple[float, float]]:
    """Epoch → the position offset of a step that jumped back, held at that fix."""
    offsets: dict[int, tuple[float, float]] = {}
    find_steps(e, calibration_from_section(section), offsets=offsets)
    return offsets


def _without_steps(e: CleanErrors, steps: Sequence[Sequence[int]]) -> CleanErrors:
    keep = np.ones(e.displacement_m.size, dtype=bool)
    still_keep = np.ones(e.displacement_m.size, dtype=bool)
    for step in steps:
        keep[list(step)] = False
        still_keep[step[0]:step[-1] + 1] = False  # standing: offsets from the anchor while jumped
    return replace(e, displacement_m=e.displacement_m[keep], speed_mps=e.speed_mps[keep],
                   standstill_offset_m=e.standstill_offset_m[still_keep],
                   standstill_motion_m=e.standstill_motion_m[still_keep])


def loso_margin(per_session_max: Sequence[float]) -> float:
    """The leave-one-session-out margin described in the module docstring."""
    if len(per_session_max) < 2:
        return MIN_MARGIN
    worst = 0.0
    for i, value in enumerate(per_session_max):
        others = max(v for j, v in enumerate(per_session_max) if j != i)
        worst = max(worst, value / others if others > 0 else math.inf)
    return max(MIN_MARGIN, MARGIN_SAFETY * worst)


def calibrate(errors: Sequence[CleanErrors], predictor: Predictor,
              receiver_errors: bool = True,
              target_per_hour: float = TARGET_PER_HOUR) -> dict[str, Any]:
    """The calibration section for one predictor, thresholds without the position steps
    that jump back (the module docstring). ``receiver_errors`` False (a cm-level receiver,
    ``reference_baseline_m`` 0): no steps are looked for, the thresholds cover everything.
    ``section["false_alarms"]``: per static threshold, what ``TailFit.prediction`` says."""
    steps: list[list[list[int]]] = [[] for _ in errors]
    for _ in range(STEP_ITERATIONS if receiver_errors else 1):
        section = _thresholds([_without_steps(e, s) for e, s in zip(errors, steps, strict=True)],
                              predictor, target_per_hour)
        cal = calibration_from_section(section)
        if not receiver_errors:
            break
        # (the first round's displacement threshold still covers the jumps themselves; the
        # clean bound is then the adaptive check's, ``step_tolerance_m``)
        found = [find_steps(e, cal) for e in errors]
        if found == steps:
            break
        steps = found
    durations = [max(float(e.t_s[st[-1]] - e.t_s[st[0]]) for st in s)
                 for e, s in zip(errors, steps, strict=True) if s]
    if durations:
        section["step_revert_s"] = loso_margin(durations) * max(durations)
        section["steps_found"] = sum(len(s) for s in steps)
    return section


def share_per_hour(target_per_hour: float) -> float:
    """Each threshold's share of the target: any of them raises an alarm, so their rates
    add up (``ALARM_TESTS``)."""
    return target_per_hour / ALARM_TESTS


def calibration_from_section(section: dict[str, Any]) -> Calibration:
    from gpsguard.artifacts import calibration_from_dict

    return calibration_from_dict(section, "calibration")


def driving_hours(errors: Sequence[CleanErrors]) -> float:
    """Hours of driving the errors were judged over (each session's span of verdicts)."""
    return sum(float(e.t_s[-1] - e.t_s[0]) for e in errors if e.t_s.size > 1) / 3600.0


def _thresholds(errors: Sequence[CleanErrors], predictor: Predictor,
                target_per_hour: float) -> dict[str, Any]:
    disp = np.concatenate([e.displacement_m for e in errors])
    if disp.size < 2:
        raise BadInputError(f"{', '.join(e.session for e in errors)}: calibration needs at "
                            "least two compared epochs of clean driving")
    hours = driving_hours(errors)
    share = share_per_hour(target_per_hour)
    thresholds: dict[str, float] = {}
    predictions: dict[str, dict[str, float]] = {}
    largest: dict[str, float | None] = {}
    for key, attribute in STATIC_THRESHOLDS:
        values = [getattr(e, attribute) for e in errors]
        seen = [float(v.max()) for v in values if v.size and v.max() > 0.0]
        largest[attribute] = max(seen) if seen else None
        fit = fit_tail(values, hours)
        if fit is not None:
            thresholds[key] = fit.threshold(share)
            predictions[key] = fit.prediction(thresholds[key], share)
        elif seen:  # one positive error: nothing to fit, the paper's rule
            thresholds[key] = max(seen)
        elif key in ("displacement_threshold_m", "speed_threshold_mps"):
            raise BadInputError(f"{', '.join(e.session for e in errors)}: every clean "
                                f"{attribute} is 0: nothing to calibrate from")
    dbscan = AdaptiveDbscan(0.0, 0.0, 0, EPSILON_SIGMAS)
    for x in disp:
        dbscan.learn(float(x))
    n, mu, sigma = dbscan.state()
    cal = Calibration(
        displacement_threshold_m=thresholds["displacement_threshold_m"],
        speed_threshold_mps=thresholds["speed_threshold_mps"],
        mu0_m=mu, sigma0_m=sigma, n0=n, epsilon_sigmas=EPSILON_SIGMAS,
        standstill_threshold_m=thresholds.get("standstill_threshold_m", math.inf),
        standstill_motion_threshold_m=thresholds.get("standstill_motion_threshold_m", math.inf))
    disp_max = [float(e.displacement_m.max()) for e in errors if e.displacement_m.size]
    return {
        **{k: v for k, v in cal.__dict__.items()
           if math.isfinite(v) and k not in ("step_revert_s", "reference_baseline_m",
                                             "reference_noise_m", "reference_wander_m2_s")},
        "predictor_identity": getattr(predictor, "identity", predictor.name),
        "max_displacement_error_m": largest["displacement_m"],
        "max_speed_error_mps": largest["speed_mps"],
        "max_standstill_offset_m": largest["standstill_offset_m"],
        "max_standstill_motion_m": largest["standstill_motion_m"],
        "per_session_max_displacement_m": dict(zip([e.session for e in errors], disp_max,
                                                   strict=True)),
        "p99_displacement_error_m": float(np.percentile(disp, 99)),
        "p999_displacement_error_m": float(np.percentile(disp, 99.9)),
        "epochs_used": int(disp.size),
        "false_alarms": predictions,
    }


def consistency(errors: Sequence[CleanErrors], noise_m: float,
                receiver_errors: bool = True, persist_s: float = 0.0,
                target_per_hour: float = TARGET_PER_HOUR) -> dict[str, Any]:
    """The calibration's ``consistency`` section (see ``calibrate_consistency``); the
    receiver's wandering error is fitted only with ``receiver_errors``; the along-track
    check's comparisons count after ``persist_s`` over their thresholds; each test set for
    its share of ``target_per_hour``. ``section["false_alarms"]``: per test, what
    ``TailFit.prediction`` says."""
    samples = [e.consistency for e in errors]
    model = fit_error_model(samples, noise_m, MARKOV_TAUS_S if receiver_errors else ())
    slack = RECEIVER_SLACK_PERCENTILE if receiver_errors else None
    odometer = fit_odometer_model(samples, persist_s,
                                  MARKOV_TAUS_S if receiver_errors else ())
    limits, predictions = horizon_limits(samples, model, share_per_hour(target_per_hour),
                                         driving_hours(errors), slack, odometer,
                                         levels=receiver_errors)
    section = consistency_section(ConsistencyCalibration(model, limits, odometer), samples)
    section["false_alarms"] = predictions
    return section


def gps_noise_m(errors: Sequence[CleanErrors]) -> float:
    """Per-axis GPS position noise σ, from standstill displacements (σ_disp / √2)."""
    still = np.concatenate([e.stationary_gps_m for e in errors])
    return float(np.std(still) / math.sqrt(2.0)) if still.size > 10 else 0.05
