"""The absolute heading and odometer scale that turn body-frame predictions into east/north.

Integrated yaw rate drifts with the gyro bias (0.3 deg/s is 540 degrees in half an hour),
so the heading is pulled toward the GPS course — but only on epochs the detector judged
clean, and by a bounded amount per second. A genuine bias is slow and constant, so a small
pull plus an integral term that learns the remaining bias removes it; a spoofer who turns
the GPS track faster than the bound (``max_heading_rate_dps``) makes the prediction
disagree more every epoch until the detector flags it, and flagged epochs never pull.
The same bounded, clean-only update learns the speedometer's scale error.

Until the heading is known (the car starts at rest) only the lengths of the two
displacements can be compared; see ``Monitor``.

For a metre-level receiver (``ReferenceConfig.receiver_noise_m`` > 0, set by the
calibration) the fixed gains give way to ``ReferenceFilter``, a Kalman filter whose gain
follows the receiver's error: with fixed gains per summed epoch, a consumer receiver's
course noise (degrees over a 14 m baseline) drove the learnt gyro bias to ±0.7 deg/s and
the dead reckoning off by 3-6 % of the distance (median; 20 % at the 95th percentile).
The filter's gate rejects a course it cannot explain (a multipath jump); a heading
initialised across such a jump would have every later course rejected, so the monitor's
reference starts its heading again after ``recover_after`` rejections in a row to the same
side (a jump goes one way and comes back) — only until it has accepted as many in a row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class ReferenceConfig:
    """Gains and bounds of the heading and scale references."""

    heading_gain: float = 0.05
    """Fraction of a clean epoch's course error removed at once."""
    max_heading_rate_dps: float = 1.0
    """Bound on how fast the GPS may move the heading (deg per second of driving)."""
    bias_gain: float = 0.002
    """Integral gain: course error (rad) → gyro-bias estimate (rad/s) per clean epoch."""
    max_bias_dps: float = 1.0
    min_course_baseline_m: float = 0.4
    """A displacement shorter than this gives too noisy a course to learn from."""
    init_baseline_m: float = 5.0
    """Summed displacement needed before the heading is initialised from the GPS course."""
    scale_gain: float = 0.002
    scale_min: float = 0.9
    scale_max: float = 1.1
    min_scale_baseline_m: float = 1.0
    learn_baseline_m: float = 0.0
    """Clean displacements are summed until both the GPS and the predicted sum are this
    long, then learnt from once (0: every epoch on its own). A noisy receiver needs it:
    the length of a GPS displacement d with per-axis noise σ is on average about
    σ²/|d| too long, which learnt epoch by epoch (1–3 m at 10 Hz, σ ≈ 0.5 m) drives the
    odometer scale to its bound. The gains apply per summed epoch, the heading bound per
    second, as epoch by epoch; the heading is first initialised over at least this too."""
    receiver_noise_m: float = 0.0
    """Per-axis σ of the receiver's error in a displacement between two fixes (its white
    noise, differenced). Above 0 the fixed gains give way to a Kalman filter on heading,
    gyro bias and scale (``ReferenceFilter``) whose gain follows the receiver's error
    against each summed displacement's length; 0 = the fixed gains (cm-level fixes)."""
    receiver_wander_m2_s: float = 0.0
    """Per-axis variance the receiver's slowly wandering error adds to a displacement per
    second it spans (a Gauss–Markov error's 2σ²/τ; m²/s)."""
    heading_walk_rad2_s: float = 1e-6
    """Filter: the heading's own random walk (gyro noise, model error) per second driven."""
    bias_walk_rad2_s3: float = 1e-9
    """Filter: the gyro bias's random walk ((rad/s)² per second driven)."""
    scale_walk_per_m: float = 1e-7
    """Filter: the scale's random walk (variance per metre driven)."""
    initial_heading_sigma_rad: float = 0.05
    initial_bias_sigma_rps: float = 0.002
    initial_scale_sigma: float = 0.02
    yaw_scale_walk_per_rad: float = 1e-8
    """Filter: the gyro scale's random walk (variance per radian turned)."""
    initial_yaw_scale_sigma: float = 0.02
    gate_sigmas: float = 4.0
    """Filter: a displacement whose course or length is off by more than this many σ of
    its expected error is not learnt from."""
    recover_after: int = 0
    """Filter: until the heading is confirmed (this many courses accepted in a row since it
    was initialised), this many summed displacements in a row whose course the gate
    rejected, all off to the same side, mean the heading is wrong rather than the GPS (an
    initialisation across a multipath jump: the gate then rejects every later
    correction), and the filter starts again from the latest one's course. Once confirmed,
    never: a spoofer who turns the track must not teach it. 0 = never (the consistency
    check's slow reference)."""


class OdometryReference:
    """Absolute heading ψ (rad, CCW from east) and odometer scale, updated per epoch."""

    def __init__(self, config: ReferenceConfig | None = None) -> None:
        self.config = config or ReferenceConfig()
        self.heading_rad = 0.0
        self.heading_known = False
        self.bias_rps = 0.0
        self.scale = 1.0
        self.yaw_scale = 1.0
        """The gyro's scale factor (learnt only by the filter: 1 with fixed gains)."""
        self._init_gps = np.zeros(2)
        self._init_pred = np.zeros(2)
        self._sum = [0.0, 0.0, 0.0, 0.0, 0.0]
        """GPS east, north, predicted east, north, duration (s) summed toward the baseline."""
        self._summed = 0
        self.filter = ReferenceFilter(self.config) if self.config.receiver_noise_m > 0 else None

    def predict_en(self, window_heading_rad: NDArray[np.float64],
                   body_disp_m: NDArray[np.float64]) -> tuple[float, float]:
        """East/north displacement for windows starting at ψ + ``window_heading_rad``."""
        if body_disp_m.shape[0] == 1:
            # one window (every 10 Hz epoch): the same arithmetic on floats, without numpy's
            # per-call cost (math.cos/sin and numpy's agree bit for bit here; a test checks)
            psi1 = self.heading_rad + float(window_heading_rad[0])
            c1, s1 = math.cos(psi1), math.sin(psi1)
            x, y = float(body_disp_m[0, 0]), float(body_disp_m[0, 1])
            return self.scale * (c1 * x - s1 * y), self.scale * (s1 * x + c1 * y)
        psi = self.heading_rad + window_heading_rad
        c, s = np.cos(psi), np.sin(psi)
        east = float((c * body_disp_m[:, 0] - s * body_disp_m[:, 1]).sum())
        north = float((s * body_disp_m[:, 0] + c * body_disp_m[:, 1]).sum())
        return self.scale * east, self.scale * north

    def advance(self, heading_change_rad: float, duration_s: float, stationary: bool) -> None:
        """Move ψ over one epoch by the gyro's heading change less the learnt bias."""
        if not stationary:
            if self.filter is None:
                self.heading_rad += heading_change_rad - self.bias_rps * duration_s
            else:
                self.heading_rad += (self.yaw_scale * heading_change_rad
                                     - self.bias_rps * duration_s)
                self.filter.moving_s += duration_s
                self.filter.turned_rad += heading_change_rad
        self.heading_rad = math.remainder(self.heading_rad, math.tau)

    def learn(self, gps_en: tuple[float, float], pred_en: tuple[float, float],
              duration_s: float) -> None:
        """Pull heading, bias and scale toward a GPS displacement judged clean."""
        cfg = self.config
        if not self.heading_known:
            self._initialise(gps_en, pred_en)
            return
        epochs = 1
        if cfg.learn_baseline_m > 0.0:
            s = self._sum
            s[0] += gps_en[0]
            s[1] += gps_en[1]
            s[2] += pred_en[0]
            s[3] += pred_en[1]
            s[4] += duration_s
            self._summed += 1
            if min(math.hypot(s[0], s[1]), math.hypot(s[2], s[3])) < cfg.learn_baseline_m:
                return
            gps_en, pred_en, duration_s, epochs = (s[0], s[1]), (s[2], s[3]), s[4], self._summed
            self._reset_sum()
        if self.filter is not None:
            self._learn_filtered(gps_en, pred_en, duration_s)
            return
        gps_len = math.hypot(*gps_en)
        pred_len = math.hypot(*pred_en)
        if gps_len >= cfg.min_course_baseline_m and pred_len >= cfg.min_course_baseline_m:
            error = math.remainder(math.atan2(gps_en[1], gps_en[0])
                                   - math.atan2(pred_en[1], pred_en[0]), math.tau)
            bound = math.radians(cfg.max_heading_rate_dps) * duration_s
            gain = min(1.0, cfg.heading_gain * epochs)
            self.heading_rad += min(bound, max(-bound, gain * error))
            limit = math.radians(cfg.max_bias_dps)
            self.bias_rps = min(limit, max(-limit,
                                           self.bias_rps - cfg.bias_gain * epochs * error))
        if gps_len >= cfg.min_scale_baseline_m and pred_len >= cfg.min_scale_baseline_m:
            ratio = gps_len / pred_len
            gain = min(1.0, cfg.scale_gain * epochs)
            self.scale += gain * (ratio * self.scale - self.scale)
            self.scale = min(cfg.scale_max, max(cfg.scale_min, self.scale))

    def _learn_filtered(self, gps_en: tuple[float, float], pred_en: tuple[float, float],
                        duration_s: float) -> None:
        assert self.filter is not None
        cfg = self.config
        gps_len = math.hypot(*gps_en)
        pred_len = math.hypot(*pred_en)
        if min(gps_len, pred_len) < max(cfg.min_course_baseline_m, cfg.min_scale_baseline_m):
            return
        heading, bias, yaw_scale, ratio = self.filter.update(gps_en, pred_en, duration_s)
        if self.filter.recovered:
            self.heading_rad = math.remainder(self.heading_rad + heading, math.tau)
        else:
            bound = math.radians(cfg.max_heading_rate_dps) * duration_s
            self.heading_rad += min(bound, max(-bound, heading))
        limit = math.radians(cfg.max_bias_dps)
        self.bias_rps = min(limit, max(-limit, self.bias_rps + bias))
        self.yaw_scale = min(cfg.scale_max, max(cfg.scale_min, self.yaw_scale + yaw_scale))
        self.scale = min(cfg.scale_max, max(cfg.scale_min, self.scale * ratio))

    def _reset_sum(self) -> None:
        self._sum = [0.0, 0.0, 0.0, 0.0, 0.0]
        self._summed = 0

    def _initialise(self, gps_en: tuple[float, float], pred_en: tuple[float, float]) -> None:
        # pred_en was computed with the current ψ; sum both until the baseline is long enough
        self._init_gps += gps_en
        self._init_pred += pred_en
        baseline = max(self.config.init_baseline_m, self.config.learn_baseline_m)
        if (np.hypot(*self._init_gps) >= baseline and np.hypot(*self._init_pred) >= baseline):
            offset = (math.atan2(self._init_gps[1], self._init_gps[0])
                      - math.atan2(self._init_pred[1], self._init_pred[0]))
            self.heading_rad = math.remainder(self.heading_rad + offset, math.tau)
            self.heading_known = True

    def follow(self, other: OdometryReference) -> None:
        """Take ``other``'s heading, gyro bias and odometer scale."""
        self.heading_rad, self.bias_rps, self.scale = other.heading_rad, other.bias_rps, other.scale

    def forget_heading(self) -> None:
        """Start the heading initialisation again (after a GPS outage on the move, say)."""
        self.heading_known = False
        self._init_gps = np.zeros(2)
        self._init_pred = np.zeros(2)
        self._reset_sum()
        if self.filter is not None:
            self.filter = ReferenceFilter(self.config)


class ReferenceFilter:
    """A Kalman filter on the reference's errors, learning from summed GPS displacements.

    The state is the error of the heading (rad), of the gyro bias (rad/s) and of the
    gyro's scale factor, and apart the relative error of the odometer scale; every
    ``update`` corrects them (an error-state filter: the reference applies the
    corrections, the state returns to 0). The heading error grows by the bias error per
    second driven and by the gyro scale error per radian turned (a 1 % scale error turns
    the heading by 0.9° in a right-angle turn), and every error walks
    (``ReferenceConfig``). A summed displacement of length L measures the heading error
    at its middle (its course against the predicted one) and the scale error (the ratio
    of the lengths), both with the receiver's error of that displacement,
    σ² = receiver_noise² + receiver_wander·T per axis over its duration T, over L: a
    14 m displacement of a consumer receiver is worth little, a long run of them much.
    The gain thus follows the receiver's error instead of a fixed fraction per epoch.
    """

    def __init__(self, config: ReferenceConfig) -> None:
        self.config = config
        self.moving_s = 0.0
        """Seconds driven since the last update (the process noise's time)."""
        self.turned_rad = 0.0
        """Heading change measured by the gyro since the last update."""
        self.p = np.diag([config.initial_heading_sigma_rad ** 2,
                          config.initial_bias_sigma_rps ** 2,
                          config.initial_yaw_scale_sigma ** 2])
        self.p_scale = config.initial_scale_sigma ** 2
        self.rejected = 0
        """Courses rejected in a row, all off to the side ``_rejected_side``."""
        self._rejected_side = 0.0
        self.accepted = 0
        """Courses accepted in a row since the heading was (re)initialised."""
        self.confirmed = False
        """``recover_after`` courses were accepted in a row: no restart any more."""
        self.recovered = False
        """The last update started the heading again (``ReferenceConfig.recover_after``)."""

    def update(self, gps_en: tuple[float, float], pred_en: tuple[float, float],
               duration_s: float) -> tuple[float, float, float, float]:
        """(heading correction rad, bias correction rad/s, gyro scale correction, odometer
        scale factor) from one summed displacement of ``duration_s``."""
        cfg = self.config
        t, turned = self.moving_s, self.turned_rad
        self.moving_s, self.turned_rad = 0.0, 0.0
        phi = np.array([[1.0, t, turned], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        self.p = phi @ self.p @ phi.T + np.diag([cfg.heading_walk_rad2_s * t,
                                                 cfg.bias_walk_rad2_s3 * t,
                                                 cfg.yaw_scale_walk_per_rad * abs(turned)])
        gps_len = math.hypot(*gps_en)
        pred_len = math.hypot(*pred_en)
        r = (cfg.receiver_noise_m ** 2 + cfg.receiver_wander_m2_s * duration_s) / gps_len ** 2
        # the course measures the heading error at the displacement's middle
        share = min(1.0, duration_s / t) if t > 0 else 1.0
        h = np.array([1.0, -0.5 * duration_s, -0.5 * share * turned])
        ph = self.p @ h
        innovation_var = float(h @ ph) + r
        course = math.remainder(math.atan2(gps_en[1], gps_en[0])
                                - math.atan2(pred_en[1], pred_en[0]), math.tau)
        dx = np.zeros(3)
        self.recovered = False
        # a displacement the filter's own error cannot explain (a multipath jump the
        # checks let through) teaches nothing
        if course ** 2 <= cfg.gate_sigmas ** 2 * innovation_var:
            gain = ph / innovation_var
            dx = gain * course
            self.p = self.p - np.outer(gain, ph)
            self.rejected = 0
            self.accepted += 1
            self.confirmed = self.confirmed or self.accepted >= cfg.recover_after
        else:
            side = math.copysign(1.0, course)
            self.rejected = self.rejected + 1 if side == self._rejected_side else 1
            self._rejected_side = side
            self.accepted = 0
            if 0 < cfg.recover_after <= self.rejected and not self.confirmed:
                # the heading, not the GPS: a multipath jump goes one way and comes back
                dx[0] = course
                self.p[0, :] = 0.0
                self.p[:, 0] = 0.0
                self.p[0, 0] = max(cfg.initial_heading_sigma_rad ** 2, r)
                self.rejected = 0
                self.recovered = True
        self.p_scale += cfg.scale_walk_per_m * pred_len
        ratio_error = gps_len / pred_len - 1.0
        ratio = 1.0
        if ratio_error ** 2 <= cfg.gate_sigmas ** 2 * (self.p_scale + r):
            k = self.p_scale / (self.p_scale + r)
            self.p_scale *= 1.0 - k
            ratio = 1.0 + k * ratio_error
        # the heading error grows by (learnt − true bias) per second and by (true − learnt
        # gyro scale) per radian: remove both
        return float(dx[0]), -float(dx[1]), float(dx[2]), ratio
