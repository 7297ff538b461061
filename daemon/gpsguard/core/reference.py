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


class OdometryReference:
    """Absolute heading ψ (rad, CCW from east) and odometer scale, updated per epoch."""

    def __init__(self, config: ReferenceConfig | None = None) -> None:
        self.config = config or ReferenceConfig()
        self.heading_rad = 0.0
        self.heading_known = False
        self.bias_rps = 0.0
        self.scale = 1.0
        self._init_gps = np.zeros(2)
        self._init_pred = np.zeros(2)
        self._sum = [0.0, 0.0, 0.0, 0.0, 0.0]
        """GPS east, north, predicted east, north, duration (s) summed toward the baseline."""
        self._summed = 0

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
            self.heading_rad += heading_change_rad - self.bias_rps * duration_s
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

    def forget_heading(self) -> None:
        """Start the heading initialisation again (after a GPS outage on the move, say)."""
        self.heading_known = False
        self._init_gps = np.zeros(2)
        self._init_pred = np.zeros(2)
        self._reset_sum()
