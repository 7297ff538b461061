"""Baseline detector rows for the evaluation: the ``chi2-gate`` row (see docs/baselines.md).

``Chi2GateMonitor`` is the check PX4's EKF2 and ArduPilot's EKF3 put in front of GPS fusion:
a Kalman filter dead-reckons on the vehicle's speed and yaw rate, and a GPS position whose
innovation lies more than 5 σ outside the innovation covariance is not fused. Here the
filter's state is [east (m), north (m), heading ψ (rad, CCW from east), odometer scale k],
propagated once per 0.1 s epoch with the predictor's body-frame window displacements, and a
rejected fix is the row's alarm. After ``reset_after_s`` of continuous rejection the position
is reset to the GPS, as PX4 does: the filter recovers from its own errors that way, and a
patient spoofer gets in the same way.

The per-epoch path uses ``math`` on Python floats and hand-written algebra on the 4×4
covariance (stored as its 10 upper-triangle entries): the evaluation runs millions of epochs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.align import GRID_DT_S
from gpsguard.core.detector import AttackType
from gpsguard.core.monitor import GpsFix, Verdict
from gpsguard.core.motion import EpochMotion

GPS_WANDER_S = 10.0
"""Placeholder until calibration measures the drift: GPS error wanders by its σ in this time."""

_P00, _P01, _P02, _P03, _P11, _P12, _P13, _P22, _P23, _P33 = range(10)
"""Index of P[i][j] (i ≤ j) in the flat covariance; the state order is e, n, ψ, k."""


@dataclass(frozen=True)
class Chi2GateConfig:
    """Noises (from the sensor specs of docs/synthetic-drives.md), gate and timing."""

    gps_sigma_m: float = 0.5
    """GPS position noise σ per axis (m); the evaluation measures it on clean drives."""
    speed_noise_mps: float = 0.1
    """Speed error the odometry does not model (noise ~0.05 km/h; 20–50 ms lag at 2 m/s²)."""
    distance_noise_frac: float = 0.01
    """Odometer error beyond the estimated scale, as a fraction of the distance driven."""
    gps_drift_mps: float = 0.5 / math.sqrt(GPS_WANDER_S)
    """Random walk of the GPS error (m/√s): a receiver whose error wanders (Gauss-Markov σ_m,
    τ) has about σ_m·√(2/τ). Default: ``gps_sigma_m / √GPS_WANDER_S``."""
    scale_sigma: float = 0.03
    """Prior σ of the odometer scale k (speedometers over-read by 0.5–3 %)."""
    scale_walk_per_rt_s: float = 1e-4
    """Random walk of k (per √s): tyre wear and pressure change it slowly."""
    yaw_rate_noise_dps: float = 0.1
    """White noise on each 100 Hz yaw-rate sample (spec 0.08–0.12 deg/s)."""
    yaw_bias_dps: float = 0.1
    """Gyro bias left after the front end's standstill learning, plus its drift (deg/s)."""
    yaw_scale_frac: float = 0.015
    """Gyro scale error (0.5–1.5 %) as a fraction of the heading change."""
    gate_sigmas: float = 5.0
    """Innovation gate: PX4 EKF2_GPS_P_GATE and ArduPilot EK3_POS_I_GATE default to 5 σ."""
    reset_after_s: float = 5.0
    """Continuous rejection for this long resets the position to the GPS (PX4: 7 s)."""
    max_gap_s: float = 2.0
    """A fix after a longer interval without fixes only re-anchors (as ``Monitor``)."""
    init_baseline_m: float = 5.0
    """Summed GPS and predicted displacement needed to initialise ψ from the course."""
    min_heading_sigma_deg: float = 1.0
    """Floor on the σ of ψ when it is initialised from the course."""
    moving_speed_mps: float = 0.5
    """Below this a speed counts as 'shows no motion' when typing a rejection."""

    @classmethod
    def from_gps_sigma(cls, gps_sigma_m: float,
                       gps_drift_mps: float | None = None) -> Chi2GateConfig:
        """The default sensor noises with the GPS noise measured on clean drives.

        ``gps_sigma_m``: white GPS noise σ per axis (m). ``gps_drift_mps``: the GPS error's
        random walk (m/√s); None assumes the error wanders by σ in ``GPS_WANDER_S``.
        """
        if not (math.isfinite(gps_sigma_m) and gps_sigma_m > 0.0):
            raise ValueError(f"gps_sigma_m must be a positive number of metres, "
                             f"got {gps_sigma_m}")
        if gps_drift_mps is None:
            gps_drift_mps = gps_sigma_m / math.sqrt(GPS_WANDER_S)
        if not (math.isfinite(gps_drift_mps) and gps_drift_mps >= 0.0):
            raise ValueError(f"gps_drift_mps must be a number >= 0 (m/√s), got {gps_drift_mps}")
        return replace(cls(), gps_sigma_m=gps_sigma_m, gps_drift_mps=gps_drift_mps)


def chi2_gate_monitor(gps_noise_m: float,
                      gps_drift_mps: float | None = None) -> Chi2GateMonitor:
    """The evaluation's ``chi2-gate`` row for a calibrated GPS noise σ (m, per axis)."""
    return Chi2GateMonitor(Chi2GateConfig.from_gps_sigma(gps_noise_m, gps_drift_mps))


@dataclass
class _Pending:
    """What the vehicle's sensors said since the last fix."""

    duration_s: float = 0.0
    moving_s: float = 0.0
    distance_m: float = 0.0
    turned_rad: float = 0.0
    """Sum of |heading change| (rad)."""
    speed_integral_m: float = 0.0
    pred_east_m: float = 0.0
    pred_north_m: float = 0.0


class Chi2GateMonitor:
    """EKF dead reckoning with a 5 σ GPS innovation gate; the ``Monitor`` interface."""

    def __init__(self, config: Chi2GateConfig | None = None) -> None:
        self.config = config or Chi2GateConfig()
        cfg = self.config
        self._r = cfg.gps_sigma_m ** 2
        self._bias_var = math.radians(cfg.yaw_bias_dps) ** 2
        self._rate_white_var = math.radians(cfg.yaw_rate_noise_dps) ** 2 * GRID_DT_S
        self._speed_var = cfg.speed_noise_mps ** 2
        self._distance_var = cfg.distance_noise_frac ** 2
        self._turn_var = cfg.yaw_scale_frac ** 2
        self._scale_walk_var = cfg.scale_walk_per_rt_s ** 2
        self._drift_var = cfg.gps_drift_mps ** 2
        self._east_m = 0.0
        self._north_m = 0.0
        self._psi_rad = 0.0
        self._scale = 1.0
        self._p = [0.0] * 10
        self._heading_known = False
        self._init_gps = [0.0, 0.0]
        self._init_pred = [0.0, 0.0]
        self._last_fix: GpsFix | None = None
        self._last_fused_t_s = 0.0
        self._pending = _Pending()

    @property
    def heading_known(self) -> bool:
        return self._heading_known

    @property
    def heading_rad(self) -> float:
        """Estimated heading ψ (rad, CCW from east, in (-π, π])."""
        return math.remainder(self._psi_rad, math.tau)

    @property
    def scale(self) -> float:
        """Estimated odometer scale k (true distance / predicted distance)."""
        return self._scale

    @property
    def position_en(self) -> tuple[float, float]:
        """Estimated position (m, east and north in the fixes' frame)."""
        return self._east_m, self._north_m

    @property
    def covariance(self) -> list[list[float]]:
        """The 4×4 state covariance (order e, n, ψ, k; m, rad, scale)."""
        p = self._p
        upper = ((_P00, _P01, _P02, _P03), (_P01, _P11, _P12, _P13),
                 (_P02, _P12, _P22, _P23), (_P03, _P13, _P23, _P33))
        return [[p[i] for i in row] for row in upper]

    def update(self, motion: EpochMotion, body_disp_m: NDArray[np.float64],
               fix: GpsFix | None) -> Verdict | None:
        """Advance one epoch; returns a Verdict when ``fix`` could be compared."""
        self._predict(motion, body_disp_m)
        if fix is None:
            if self._pending.duration_s > self.config.max_gap_s:
                self._last_fix = None
                self._pending = _Pending()
            return None
        if self._last_fix is None:
            self._anchor(fix)
            verdict = None
        else:
            verdict = self._judge(fix)
        self._last_fix = fix
        self._pending = _Pending()
        return verdict

    def sensors_lost(self) -> None:
        """The CAN signals went stale: position and heading must be found again."""
        self._last_fix = None
        self._heading_known = False
        self._init_gps = [0.0, 0.0]
        self._init_pred = [0.0, 0.0]
        self._pending = _Pending()

    def _predict(self, motion: EpochMotion, body_disp_m: NDArray[np.float64]) -> None:
        d_east, d_north, distance = _rotate(self._psi_rad, motion.window_heading_rad,
                                            body_disp_m)
        k = self._scale
        q_pos, q_psi = self._process_noise(motion, k * distance)
        if self._heading_known:
            self._east_m += k * d_east
            self._north_m += k * d_north
            self._p = _propagate(self._p, -k * d_north, d_east, k * d_east, d_north,
                                 q_pos, q_psi, self._scale_walk_var * motion.duration_s)
        else:
            # no heading: the position stays, and may have moved the distance driven since the
            # last fix in any direction (variance D²/2 per axis)
            before = k * self._pending.distance_m
            after = before + k * distance
            grow = 0.5 * (after * after - before * before) + q_pos
            self._p[_P00] += grow
            self._p[_P11] += grow
        pending = self._pending
        if not motion.stationary:
            self._psi_rad += motion.heading_change_rad
            pending.moving_s += motion.duration_s
            pending.turned_rad += abs(motion.heading_change_rad)
        pending.duration_s += motion.duration_s
        pending.distance_m += distance
        pending.speed_integral_m += motion.speed_mps * motion.duration_s
        pending.pred_east_m += k * d_east
        pending.pred_north_m += k * d_north

    def _process_noise(self, motion: EpochMotion, distance_m: float) -> tuple[float, float]:
        """Position (m², per axis) and heading (rad²) variance added over this epoch.

        An error that is not a state persists over the interval since the last fix: a
        speed error σ_v builds (σ_v·T)² after T seconds, an odometer error f·D after D
        metres, a gyro bias b·T, a gyro scale error f_ψ·Σ|Δψ|. Each epoch adds its
        share ``σ²·(x₁² − x₀²)`` of that. Only the yaw rate's sample noise is white.
        """
        pending = self._pending
        t0 = pending.duration_s
        t1 = t0 + motion.duration_s
        d0 = self._scale * pending.distance_m
        d1 = d0 + distance_m
        q_pos = (self._speed_var * (t1 * t1 - t0 * t0) + self._distance_var * (d1 * d1 - d0 * d0)
                 + self._drift_var * motion.duration_s)
        if motion.stationary:
            return q_pos, 0.0
        m0 = pending.moving_s
        m1 = m0 + motion.duration_s
        a0 = pending.turned_rad
        a1 = a0 + abs(motion.heading_change_rad)
        q_psi = (self._bias_var * (m1 * m1 - m0 * m0) + self._turn_var * (a1 * a1 - a0 * a0)
                 + self._rate_white_var * motion.duration_s)
        return q_pos, q_psi

    def _judge(self, fix: GpsFix) -> Verdict:
        assert self._last_fix is not None
        cfg = self.config
        prior = (self._east_m, self._north_m)
        nu_e, nu_n = fix.east_m - prior[0], fix.north_m - prior[1]
        p = self._p
        s00, s01, s11 = p[_P00] + self._r, p[_P01], p[_P11] + self._r
        det = s00 * s11 - s01 * s01
        nis = (s11 * nu_e * nu_e - 2.0 * s01 * nu_e * nu_n + s00 * nu_n * nu_n) / det
        innovation_m = math.hypot(nu_e, nu_n)
        # the gate ellipse's radius along the innovation (√(uᵀS⁻¹u)⁻¹ σ, u = ν/|ν|)
        sigma_along_m = (innovation_m / math.sqrt(nis) if nis > 0.0
                         else math.sqrt(0.5 * (s00 + s11)))
        rejected = nis > cfg.gate_sigmas * cfg.gate_sigmas
        gps_en = (fix.east_m - self._last_fix.east_m, fix.north_m - self._last_fix.north_m)
        dt = self._pending.duration_s
        gps_speed = math.hypot(*gps_en) / dt
        sensor_speed = self._scale * self._pending.speed_integral_m / dt
        if not rejected:
            self._fuse(nu_e, nu_n, s00, s01, s11, det)
            self._last_fused_t_s = fix.t_s
            if not self._heading_known:
                self._learn_heading(gps_en)
        elif fix.t_s - self._last_fused_t_s >= cfg.reset_after_s - 1e-9:
            self._reset_position(fix, 2.0 * self._r)
        attack = self._classify(gps_speed, sensor_speed) if rejected else AttackType.NONE
        return Verdict(
            t_s=fix.t_s, attack=attack, score=math.sqrt(nis) / cfg.gate_sigmas,
            displacement_error_m=innovation_m, speed_error_mps=abs(gps_speed - sensor_speed),
            epsilon_m=cfg.gate_sigmas * sigma_along_m, deviation_m=innovation_m, static=False,
            gps_speed_mps=gps_speed, sensor_speed_mps=sensor_speed, gps_en=gps_en,
            predicted_en=(prior[0] - self._last_fix.east_m, prior[1] - self._last_fix.north_m),
            heading_known=self._heading_known)

    def _fuse(self, nu_e: float, nu_n: float, s00: float, s01: float, s11: float,
              det: float) -> None:
        """Kalman update of state and covariance with the innovation (m) and S (m²)."""
        gain, self._p = _kalman_update(self._p, s00, s01, s11, det)
        self._east_m += gain[0] * nu_e + gain[1] * nu_n
        self._north_m += gain[2] * nu_e + gain[3] * nu_n
        self._psi_rad += gain[4] * nu_e + gain[5] * nu_n
        self._scale += gain[6] * nu_e + gain[7] * nu_n

    def _learn_heading(self, gps_en: tuple[float, float]) -> None:
        """Sum displacements until the baseline is long enough, then set ψ from the course."""
        pending = self._pending
        if pending.distance_m <= 0.0:
            return
        self._init_gps[0] += gps_en[0]
        self._init_gps[1] += gps_en[1]
        self._init_pred[0] += pending.pred_east_m
        self._init_pred[1] += pending.pred_north_m
        gps_len = math.hypot(*self._init_gps)
        baseline = self.config.init_baseline_m
        if gps_len < baseline or math.hypot(*self._init_pred) < baseline:
            return
        # the predicted sum was rotated with the provisional ψ: the course offset corrects it
        offset = (math.atan2(self._init_gps[1], self._init_gps[0])
                  - math.atan2(self._init_pred[1], self._init_pred[0]))
        self._psi_rad = math.remainder(self._psi_rad + offset, math.tau)
        sigma_psi = max(math.radians(self.config.min_heading_sigma_deg),
                        math.sqrt(2.0 * self._r) / gps_len)
        p = self._p
        p[_P02] = p[_P03] = p[_P12] = p[_P13] = p[_P23] = 0.0
        p[_P22] = sigma_psi * sigma_psi
        p[_P33] = self.config.scale_sigma ** 2
        self._heading_known = True

    def _anchor(self, fix: GpsFix) -> None:
        """First fix, or the first after a gap: take the position, judge nothing."""
        self._reset_position(fix, self._r)
        if not self._heading_known:
            self._init_gps = [0.0, 0.0]
            self._init_pred = [0.0, 0.0]

    def _reset_position(self, fix: GpsFix, variance_m2: float) -> None:
        """Set the position to ``fix`` with ``variance_m2`` per axis, uncorrelated with ψ, k."""
        self._east_m, self._north_m = fix.east_m, fix.north_m
        p = self._p
        p[_P00] = p[_P11] = variance_m2
        p[_P01] = p[_P02] = p[_P03] = p[_P12] = p[_P13] = 0.0
        self._last_fused_t_s = fix.t_s

    def _classify(self, gps_speed_mps: float, sensor_speed_mps: float) -> AttackType:
        moving = self.config.moving_speed_mps
        if gps_speed_mps < moving <= sensor_speed_mps:
            return AttackType.OVERSHOOT
        if sensor_speed_mps < moving <= gps_speed_mps:
            return AttackType.STOP
        return AttackType.TURN_BY_TURN


def _propagate(p: list[float], a: float, b: float, c: float, d: float, q_pos: float,
               q_psi: float, q_scale: float) -> list[float]:
    """F P Fᵀ + Q for F = I + [[0,0,a,b],[0,0,c,d],0,0] (∂position/∂ψ, ∂position/∂k)."""
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = p
    a02 = p02 + a * p22 + b * p23
    a03 = p03 + a * p23 + b * p33
    a12 = p12 + c * p22 + d * p23
    a13 = p13 + c * p23 + d * p33
    return [p00 + a * p02 + b * p03 + a * a02 + b * a03 + q_pos,
            p01 + a * p12 + b * p13 + c * a02 + d * a03,
            a02, a03,
            p11 + c * p12 + d * p13 + c * a12 + d * a13 + q_pos,
            a12, a13,
            p22 + q_psi, p23, p33 + q_scale]


def _rotate(psi_rad: float, window_heading_rad: NDArray[np.float64],
            body_disp_m: NDArray[np.float64]) -> tuple[float, float, float]:
    """Body-frame window displacements → (east, north, path length) in metres, at ψ."""
    d_east = d_north = distance = 0.0
    for w, (dx, dy) in zip(window_heading_rad.tolist(), body_disp_m.tolist(), strict=True):
        c, s = math.cos(psi_rad + w), math.sin(psi_rad + w)
        d_east += c * dx - s * dy
        d_north += s * dx + c * dy
        distance += math.hypot(dx, dy)
    return d_east, d_north, distance


def _kalman_update(p: list[float], s00: float, s01: float, s11: float,
                   det: float) -> tuple[tuple[float, ...], list[float]]:
    """K = P Hᵀ S⁻¹ (row by row, flattened) and P − K H P, for H = [I₂ 0]."""
    p00, p01, p02, p03, p11, p12, p13, p22, p23, p33 = p
    i00, i01, i11 = s11 / det, -s01 / det, s00 / det
    k00, k01 = p00 * i00 + p01 * i01, p00 * i01 + p01 * i11
    k10, k11 = p01 * i00 + p11 * i01, p01 * i01 + p11 * i11
    k20, k21 = p02 * i00 + p12 * i01, p02 * i01 + p12 * i11
    k30, k31 = p03 * i00 + p13 * i01, p03 * i01 + p13 * i11
    updated = [p00 - k00 * p00 - k01 * p01, p01 - k00 * p01 - k01 * p11,
               p02 - k00 * p02 - k01 * p12, p03 - k00 * p03 - k01 * p13,
               p11 - k10 * p01 - k11 * p11, p12 - k10 * p02 - k11 * p12,
               p13 - k10 * p03 - k11 * p13,
               p22 - k20 * p02 - k21 * p12, p23 - k20 * p03 - k21 * p13,
               p33 - k30 * p03 - k31 * p13]
    return (k00, k01, k10, k11, k20, k21, k30, k31), updated
