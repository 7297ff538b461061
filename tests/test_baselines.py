"""The chi2-gate baseline row: a dead-reckoning EKF with a 5 σ innovation gate on the GPS.

Drives are built epoch by epoch through the real CAN front end (``MotionFrontEnd``) and the
dead-reckoning predictor, from constant-speed, constant-yaw-rate segments whose exact
trajectory gives the GPS fixes (plus seeded noise where a test says so).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pytest
from numpy.typing import NDArray

from gpsguard.core.align import WINDOW_SAMPLES
from gpsguard.core.detector import AttackType
from gpsguard.core.geo import LocalFrame
from gpsguard.core.monitor import GpsFix, Verdict
from gpsguard.core.motion import EpochMotion, MotionFrontEnd
from gpsguard.core.predictor import DeadReckoningPredictor
from gpsguard_tools.baselines import (
    Chi2GateConfig,
    Chi2GateMonitor,
    _kalman_update,
    _propagate,
    chi2_gate_monitor,
)
from gpsguard_tools.prepare import (
    EpochMonitor,
    PreparedDrive,
    epoch_fixes,
    place_fixes,
    run_monitor,
)

EPOCH_S = 0.1
GATE = 5.0


@dataclass(frozen=True)
class Epoch:
    """One 0.1 s epoch: what the sensors said, and where the car truly was at its end."""

    motion: EpochMotion
    body: NDArray[np.float64]
    t_s: float
    east_m: float
    north_m: float
    heading_rad: float


Segment = tuple[float, float, float]
"""(duration s, true speed m/s, true yaw rate rad/s CCW), constant over the segment."""


def simulate(segments: list[Segment], heading0_rad: float = 0.0, speed_scale: float = 1.0,
             gyro_bias_rps: float = 0.0) -> list[Epoch]:
    """Epochs of a drive; the speedometer reads ``speed_scale`` × truth, the gyro adds a bias."""
    front_end = MotionFrontEnd()
    predictor = DeadReckoningPredictor()
    east = north = t = 0.0
    heading = heading0_rad
    epochs = []
    for duration_s, speed, rate in segments:
        for _ in range(round(duration_s / EPOCH_S)):
            motion = front_end.process(np.full(WINDOW_SAMPLES, speed * speed_scale),
                                       np.full(WINDOW_SAMPLES, rate + gyro_bias_rps))
            east, north, heading = _arc(east, north, heading, speed, rate, EPOCH_S)
            t += EPOCH_S
            epochs.append(Epoch(motion, predictor.predict_body(motion.features), round(t, 6),
                                east, north, heading))
    return epochs


def _arc(east: float, north: float, heading: float, speed: float, rate: float,
         dt: float) -> tuple[float, float, float]:
    """Exact motion at constant speed and yaw rate."""
    end = heading + rate * dt
    if abs(rate) < 1e-12:
        return east + speed * dt * math.cos(heading), north + speed * dt * math.sin(heading), end
    radius = speed / rate
    return (east + radius * (math.sin(end) - math.sin(heading)),
            north - radius * (math.cos(end) - math.cos(heading)), end)


Offset = Callable[[float], tuple[float, float]]


def fixes_for(epochs: list[Epoch], sigma_m: float = 0.0, seed: int = 0,
              offset: Offset | None = None,
              missing: Callable[[float], bool] | None = None) -> list[GpsFix | None]:
    """A fix at every epoch's end: truth + N(0, σ²) per axis + ``offset(t)``."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, sigma_m, (len(epochs), 2)) if sigma_m > 0 else np.zeros((
        len(epochs), 2))
    fixes: list[GpsFix | None] = []
    for ep, (ne, nn) in zip(epochs, noise.tolist(), strict=True):
        if missing is not None and missing(ep.t_s):
            fixes.append(None)
            continue
        oe, on = offset(ep.t_s) if offset is not None else (0.0, 0.0)
        fixes.append(GpsFix(ep.t_s, ep.east_m + ne + oe, ep.north_m + nn + on))
    return fixes


def run(monitor: EpochMonitor, epochs: list[Epoch],
        fixes: list[GpsFix | None]) -> list[Verdict | None]:
    return [monitor.update(ep.motion, ep.body, fix)
            for ep, fix in zip(epochs, fixes, strict=True)]


def judged(verdicts: list[Verdict | None]) -> list[Verdict]:
    return [v for v in verdicts if v is not None]


def at(verdicts: list[Verdict | None], t_s: float) -> Verdict:
    found = [v for v in judged(verdicts) if abs(v.t_s - t_s) < 1e-6]
    assert len(found) == 1, f"no verdict at {t_s} s"
    return found[0]


def angle_between(a: float, b: float) -> float:
    return abs(math.remainder(a - b, math.tau))


REST: Segment = (3.0, 0.0, 0.0)
STRAIGHT_30_DEG = simulate([REST, (60.0, 15.0, 0.0)], heading0_rad=math.radians(30.0))
TURN_R100 = simulate([REST, (60.0, 15.0, 0.15)], heading0_rad=math.radians(-60.0))
STILL = simulate([(300.0, 0.0, 0.0)])
STILL_MODEL = replace(Chi2GateConfig.from_gps_sigma(0.1, gps_drift_mps=0.0),
                      speed_noise_mps=0.0)
"""At a standstill with these noises the filter's model is exactly the truth."""


@pytest.mark.parametrize("epochs", [STRAIGHT_30_DEG, TURN_R100], ids=["straight", "turn"])
def test_clean_drives_with_gps_noise_are_never_rejected(epochs: list[Epoch]) -> None:
    monitor = chi2_gate_monitor(0.05)
    verdicts = judged(run(monitor, epochs, fixes_for(epochs, sigma_m=0.05, seed=3)))
    assert len(verdicts) == len(epochs) - 1
    assert not any(v.anomalous for v in verdicts)
    # ~600 fixes of a consistent filter: the largest normalised innovation stays under 4.5 σ
    # (p ≈ 0.03), and the mean NIS is near its χ²₂ value of 2 — the spec noises are a little
    # conservative (1.6 here), ten times their variance would give 1.0
    nis = np.array([(GATE * v.score) ** 2 for v in verdicts])
    assert nis.max() < 4.5 ** 2
    assert 1.3 < nis.mean() < 2.5
    assert monitor.heading_known
    assert angle_between(monitor.heading_rad, epochs[-1].heading_rad) < math.radians(0.5)


def test_heading_is_initialised_from_the_gps_course_after_5_m() -> None:
    epochs = simulate([REST, (10.0, 2.0, 0.0)], heading0_rad=math.radians(130.0))
    monitor = Chi2GateMonitor(Chi2GateConfig.from_gps_sigma(0.02))
    verdicts = judged(run(monitor, epochs, fixes_for(epochs)))
    first_known = next(v for v in verdicts if v.heading_known)
    driven_m = 2.0 * (first_known.t_s - REST[0])
    assert 5.0 <= driven_m < 5.0 + 2.0 * EPOCH_S + 1e-9
    assert angle_between(monitor.heading_rad, math.radians(130.0)) < math.radians(0.1)
    assert not any(v.anomalous for v in verdicts)


def test_before_the_heading_is_known_only_the_position_is_gated() -> None:
    # the car drives 4 m east, the GPS says north: without a heading only lengths can compare
    epochs = simulate([REST, (4.0, 1.0, 0.0)], heading0_rad=0.0)
    north_instead = [GpsFix(ep.t_s, 0.0, math.hypot(ep.east_m, ep.north_m)) for ep in epochs]
    monitor = chi2_gate_monitor(0.05)
    verdicts = judged(run(monitor, epochs, list(north_instead)))
    assert not monitor.heading_known
    assert not any(v.anomalous for v in verdicts)


def test_a_10_m_jump_is_rejected_and_not_fused() -> None:
    epochs = STRAIGHT_30_DEG
    jump_t = 30.0
    left = (10.0 * -math.sin(math.radians(30.0)), 10.0 * math.cos(math.radians(30.0)))
    monitor = chi2_gate_monitor(0.05)
    verdicts = run(monitor, epochs, fixes_for(
        epochs, sigma_m=0.05, seed=4, offset=lambda t: left if abs(t - jump_t) < 1e-6 else
        (0.0, 0.0)))
    jump = at(verdicts, jump_t)
    assert jump.anomalous and jump.attack is AttackType.TURN_BY_TURN
    assert jump.score > 1.0
    assert jump.displacement_error_m == pytest.approx(10.0, abs=0.3)
    assert jump.score == pytest.approx(jump.displacement_error_m / jump.epsilon_m)
    after = at(verdicts, jump_t + EPOCH_S)
    assert not after.anomalous  # the jump was not fused: the filter stayed on the true track
    assert [v.t_s for v in judged(verdicts) if v.anomalous] == [jump_t]


@pytest.mark.parametrize(("offset_m", "anomalous"), [(0.6, False), (0.8, True)])
def test_gate_ratio_at_a_standstill_is_the_offset_over_5_sqrt2_sigma(
        offset_m: float, anomalous: bool) -> None:
    # anchor with variance σ², no process noise: S = 2σ² I for the next fix
    epochs = STILL[:2]
    direction = (0.6, 0.8)
    fixes: list[GpsFix | None] = [
        GpsFix(epochs[0].t_s, 0.0, 0.0),
        GpsFix(epochs[1].t_s, offset_m * direction[0], offset_m * direction[1])]
    verdict = judged(run(Chi2GateMonitor(STILL_MODEL), epochs, fixes))[0]
    sigma_s = 0.1 * math.sqrt(2.0)
    assert verdict.score == pytest.approx(offset_m / (GATE * sigma_s), rel=1e-9)
    assert verdict.epsilon_m == pytest.approx(GATE * sigma_s, rel=1e-9)
    assert verdict.displacement_error_m == pytest.approx(offset_m, rel=1e-9)
    assert verdict.anomalous is anomalous
    assert verdict.attack is (AttackType.STOP if anomalous else AttackType.NONE)


def test_gate_ratio_on_the_move_is_the_mahalanobis_distance_of_the_innovation() -> None:
    epochs = TURN_R100
    fixes = fixes_for(epochs, sigma_m=0.05, seed=5)
    monitor = chi2_gate_monitor(0.05)
    k = 400
    run(monitor, epochs[:k], fixes[:k])
    probe = copy.deepcopy(monitor)
    probe.update(epochs[k].motion, epochs[k].body, None)
    prior = np.array(probe.position_en)
    s = np.array(probe.covariance)[:2, :2] + 0.05 ** 2 * np.eye(2)
    fix = GpsFix(epochs[k].t_s, epochs[k].east_m + 0.3, epochs[k].north_m - 0.2)
    verdict = monitor.update(epochs[k].motion, epochs[k].body, fix)
    assert verdict is not None
    nu = np.array([fix.east_m, fix.north_m]) - prior
    distance = float(np.sqrt(nu @ np.linalg.solve(s, nu)))
    assert verdict.score == pytest.approx(distance / GATE, rel=1e-9)
    assert verdict.epsilon_m == pytest.approx(GATE * np.linalg.norm(nu) / distance, rel=1e-9)
    assert verdict.anomalous is (distance > GATE)


def test_normalised_innovations_follow_chi2_with_2_dof_when_the_model_is_true() -> None:
    fixes = fixes_for(STILL, sigma_m=0.1, seed=6)
    verdicts = judged(run(Chi2GateMonitor(STILL_MODEL), STILL, fixes))
    nis = np.array([(GATE * v.score) ** 2 for v in verdicts])
    assert nis.mean() == pytest.approx(2.0, abs=0.15)  # E[χ²₂] = 2; std of the mean 0.04


@pytest.mark.parametrize("reset_after_s", [5.0, 8.0])
def test_after_reset_after_s_of_rejection_the_position_is_reset_to_the_gps(
        reset_after_s: float) -> None:
    epochs = STRAIGHT_30_DEG
    onset = 20.0
    monitor = Chi2GateMonitor(replace(chi2_gate_monitor(0.05).config,
                                      reset_after_s=reset_after_s))
    verdicts = judged(run(monitor, epochs, fixes_for(
        epochs, sigma_m=0.05, seed=7, offset=lambda t: (0.0, 10.0) if t >= onset else (0.0, 0.0))))
    flagged = [v.t_s for v in verdicts if v.anomalous]
    last_fused = onset - EPOCH_S
    reset_t = round(last_fused + reset_after_s, 6)
    assert flagged == pytest.approx(list(np.arange(onset, reset_t + 1e-6, EPOCH_S)))
    assert not any(v.anomalous for v in verdicts if v.t_s > reset_t)
    east, north = monitor.position_en
    assert math.hypot(east - epochs[-1].east_m, north - (epochs[-1].north_m + 10.0)) < 0.3


@pytest.mark.parametrize(("gap_s", "re_anchored"), [(3.0, True), (1.5, False)])
def test_a_fix_after_a_gap_longer_than_2_s_only_re_anchors(gap_s: float,
                                                           re_anchored: bool) -> None:
    epochs = STRAIGHT_30_DEG
    start = 20.0
    end = start + gap_s
    monitor = chi2_gate_monitor(0.05)
    fixes = fixes_for(epochs, sigma_m=0.05, seed=8,
                      offset=lambda t: (20.0, 0.0) if t >= end else (0.0, 0.0),
                      missing=lambda t: start <= t < end - 1e-6)
    verdicts = run(monitor, epochs, fixes)
    first_back = verdicts[next(i for i, ep in enumerate(epochs) if ep.t_s >= end - 1e-6)]
    if re_anchored:
        assert first_back is None
        assert not any(v.anomalous for v in judged(verdicts))
    else:
        assert first_back is not None and first_back.anomalous


def test_gps_driving_off_while_the_car_stands_is_a_stop() -> None:
    epochs = simulate([REST, (20.0, 10.0, 0.0), (20.0, 0.0, 0.0)])
    stop_t = epochs[-1].t_s - 20.0
    fixes = fixes_for(epochs, sigma_m=0.05, seed=9,
                      offset=lambda t: (3.0 * max(0.0, t - stop_t - 5.0), 0.0))
    verdicts = judged(run(chi2_gate_monitor(0.05), epochs, fixes))
    first = next(v for v in verdicts if v.anomalous)
    assert stop_t + 5.0 < first.t_s < stop_t + 6.0
    assert first.attack is AttackType.STOP


def test_gps_halting_while_the_car_drives_is_an_overshoot() -> None:
    epochs = simulate([REST, (40.0, 15.0, 0.0)])
    halt_t = 25.0
    at_halt = next(ep for ep in epochs if ep.t_s >= halt_t - 1e-6)
    fixes = [GpsFix(ep.t_s, ep.east_m, ep.north_m) if ep.t_s < halt_t - 1e-6
             else GpsFix(ep.t_s, at_halt.east_m, at_halt.north_m) for ep in epochs]
    verdicts = judged(run(chi2_gate_monitor(0.05), epochs, list(fixes)))
    first = next(v for v in verdicts if v.anomalous)
    assert first.t_s < halt_t + 0.5
    assert first.attack is AttackType.OVERSHOOT


def test_odometer_scale_is_learnt_and_a_gyro_bias_tolerated() -> None:
    epochs = simulate([REST, (120.0, 15.0, 0.0), (30.0, 15.0, 0.1), (120.0, 15.0, 0.0)],
                      heading0_rad=1.0, speed_scale=1.03, gyro_bias_rps=math.radians(0.2))
    monitor = chi2_gate_monitor(0.05)
    verdicts = judged(run(monitor, epochs, fixes_for(epochs, sigma_m=0.05, seed=10)))
    assert not any(v.anomalous for v in verdicts)
    assert monitor.scale == pytest.approx(1.0 / 1.03, abs=0.002)


def test_lost_sensors_forget_position_and_heading() -> None:
    epochs = STRAIGHT_30_DEG
    monitor = chi2_gate_monitor(0.05)
    run(monitor, epochs[:300], fixes_for(epochs[:300]))
    assert monitor.heading_known
    monitor.sensors_lost()
    assert not monitor.heading_known
    far = GpsFix(epochs[300].t_s, 1000.0, 1000.0)
    assert monitor.update(epochs[300].motion, epochs[300].body, far) is None
    assert monitor.position_en == (1000.0, 1000.0)


def test_run_monitor_drives_the_row_like_any_other() -> None:
    epochs = STRAIGHT_30_DEG
    t = np.array([ep.t_s for ep in epochs])
    east = np.array([ep.east_m for ep in epochs])
    north = np.array([ep.north_m for ep in epochs])
    north[t > 30.0] += 10.0
    gps_t, east, north = (np.concatenate([[0.0], x]) for x in (t, east, north))  # + the anchor
    _, fix_epoch, fix_offset, counts = place_fixes(gps_t)
    prepared = PreparedDrive("synthetic", LocalFrame(37.39, -122.05), 0.0, t,
                             [ep.motion for ep in epochs], gps_t, east, north, EPOCH_S,
                             np.array([ep.motion.speed_mps for ep in epochs]), fix_epoch,
                             fix_offset, counts)
    bodies: list[NDArray[np.float64] | None] = [ep.body for ep in epochs]
    result = run_monitor(chi2_gate_monitor(0.05), prepared, bodies,
                         epoch_fixes(prepared, east, north))
    assert result.decided.sum() == len(epochs) - 1
    flagged_t = t[result.flagged]
    assert flagged_t[0] == pytest.approx(30.1) and flagged_t[-1] == pytest.approx(35.0)
    assert np.all(result.score[result.flagged] > 1.0)


def test_gps_sigma_must_be_positive() -> None:
    for bad in (0.0, -0.1, math.nan):
        with pytest.raises(ValueError, match="gps_sigma_m"):
            Chi2GateConfig.from_gps_sigma(bad)
    with pytest.raises(ValueError, match="gps_drift_mps"):
        Chi2GateConfig.from_gps_sigma(0.1, gps_drift_mps=-1.0)
    assert chi2_gate_monitor(0.3).config.gps_sigma_m == 0.3


def _random_covariance(rng: np.random.Generator) -> NDArray[np.float64]:
    a = rng.normal(size=(4, 4))
    return a @ a.T + 0.1 * np.eye(4)


def _flat(p: NDArray[np.float64]) -> list[float]:
    return [float(p[i, j]) for i in range(4) for j in range(i, 4)]


def test_hand_written_propagation_is_f_p_ft_plus_q() -> None:
    rng = np.random.default_rng(11)
    p = _random_covariance(rng)
    a, b, c, d, q_pos, q_psi, q_k = rng.uniform(0.1, 2.0, 7).tolist()
    f = np.eye(4)
    f[0, 2], f[0, 3], f[1, 2], f[1, 3] = a, b, c, d
    expected = f @ p @ f.T + np.diag([q_pos, q_pos, q_psi, q_k])
    assert _propagate(_flat(p), a, b, c, d, q_pos, q_psi, q_k) == pytest.approx(
        _flat(expected), rel=1e-12)


def test_hand_written_update_is_the_kalman_update() -> None:
    rng = np.random.default_rng(12)
    p = _random_covariance(rng)
    h = np.hstack([np.eye(2), np.zeros((2, 2))])
    s = h @ p @ h.T + 0.3 * np.eye(2)
    k = p @ h.T @ np.linalg.inv(s)
    gain, updated = _kalman_update(_flat(p), s[0, 0], s[0, 1], s[1, 1], float(np.linalg.det(s)))
    assert list(gain) == pytest.approx(k.ravel().tolist(), rel=1e-12)
    assert updated == pytest.approx(_flat(p - k @ h @ p), rel=1e-10, abs=1e-12)
