"""The CAN half of the pipeline: grid samples of speed and yaw rate → per-epoch motion.

For every GPS epoch the front end turns the 100 Hz samples since the previous epoch into
predictor windows of 10 samples and the heading increments between them. Headings here
are relative: each window's samples are expressed against the heading at the window's
start (the predictor works in that body frame), and each window's start heading is given
relative to the epoch's start. The absolute heading comes from ``reference.py``.

The only state is the gyro bias, learnt while the speedometer reads zero (a standing car
does not turn), which is also when the heading is frozen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.align import GRID_DT_S, WINDOW_SAMPLES

FEATURES_PER_SAMPLE = 4
FEATURE_ORDER = ("speed_mps", "cos_psi", "sin_psi", "dt_s")
"""Per-sample feature order; a window's 40 inputs are these, sample after sample."""


@dataclass(frozen=True)
class FrontEndConfig:
    """Tuning of the motion front end."""

    bias_gain: float = 0.02
    """Fraction of the gap to the standstill yaw-rate mean taken per standstill epoch."""
    max_bias_rps: float = np.radians(2.0)
    """The learnt gyro bias is clipped to this (a bigger offset is a broken sensor)."""


@dataclass(frozen=True)
class EpochMotion:
    """What the vehicle's own sensors say happened over one GPS epoch."""

    features: NDArray[np.float64]
    """(n_windows, 40) predictor inputs, in FEATURE_ORDER sample after sample."""
    window_heading_rad: NDArray[np.float64]
    """(n_windows,) heading at each window start, relative to the epoch start (CCW +)."""
    heading_change_rad: float
    """Heading change over the whole epoch (CCW +), gyro bias removed."""
    speed_mps: float
    """Mean speedometer speed over the epoch."""
    duration_s: float
    stationary: bool
    """True when the speedometer read zero over the whole epoch."""

    @property
    def n_windows(self) -> int:
        return int(self.features.shape[0])


class MotionFrontEnd:
    """Streaming: call ``process`` once per epoch with that epoch's grid samples, in order."""

    def __init__(self, config: FrontEndConfig | None = None) -> None:
        self.config = config or FrontEndConfig()
        self.gyro_bias_rps = 0.0

    def process(self, speed_mps: NDArray[np.float64],
                yaw_rate_rps: NDArray[np.float64]) -> EpochMotion:
        """Turn ``10 * k`` grid samples (speed m/s, yaw rate rad/s CCW +) into motion."""
        n = speed_mps.size
        if n == 0 or n % WINDOW_SAMPLES or yaw_rate_rps.size != n:
            raise ValueError(f"an epoch needs a multiple of {WINDOW_SAMPLES} samples of both "
                             f"signals, got {n} speed and {yaw_rate_rps.size} yaw rate")
        if n == WINDOW_SAMPLES:
            return self._one_window(speed_mps.tolist(), yaw_rate_rps.tolist())
        stationary = bool((speed_mps <= 0.0).all())
        if stationary:
            self._learn_bias(float(yaw_rate_rps.mean()))
            rate = np.zeros(n)
        else:
            rate = yaw_rate_rps - self.gyro_bias_rps
        return _motion_from_samples(speed_mps, rate, stationary)

    def _one_window(self, speed: list[float], yaw_rate: list[float]) -> EpochMotion:
        """``process`` for one window (every 10 Hz epoch) on floats: the same operations in
        the same order as the array path — numpy sums 10 values pairwise (``_sum10``) and
        accumulates a cumulative sum in order — so the same values; on 10 samples numpy's
        per-call cost was most of the front end's time (``tests/test_pipeline.py``)."""
        stationary = all(v <= 0.0 for v in speed)
        if stationary:
            self._learn_bias(_sum10(yaw_rate) / WINDOW_SAMPLES)
            step = [0.0] * WINDOW_SAMPLES
        else:
            bias = self.gyro_bias_rps
            step = [(w - bias) * GRID_DT_S for w in yaw_rate]
        features: list[float] = []
        heading = 0.0
        for v, d in zip(speed, step, strict=True):
            heading += d
            psi = heading - 0.5 * d  # the sample's heading: the steps before it, half its own
            features += (v, math.cos(psi), math.sin(psi), GRID_DT_S)
        return EpochMotion(
            features=np.array(features).reshape(1, WINDOW_SAMPLES * FEATURES_PER_SAMPLE),
            window_heading_rad=np.zeros(1),
            heading_change_rad=_sum10(step),
            speed_mps=_sum10(speed) / WINDOW_SAMPLES,
            duration_s=WINDOW_SAMPLES * GRID_DT_S,
            stationary=stationary,
        )

    def _learn_bias(self, mean_rate_rps: float) -> None:
        cfg = self.config
        self.gyro_bias_rps += cfg.bias_gain * (mean_rate_rps - self.gyro_bias_rps)
        self.gyro_bias_rps = float(np.clip(self.gyro_bias_rps, -cfg.max_bias_rps,
                                           cfg.max_bias_rps))


def _sum10(x: list[float]) -> float:
    """``np.sum`` of 10 floats, in numpy's order: pairwise over 8 partial sums, then the rest."""
    return (((x[0] + x[1]) + (x[2] + x[3])) + ((x[4] + x[5]) + (x[6] + x[7]))) + x[8] + x[9]


def _motion_from_samples(speed_mps: NDArray[np.float64], rate_rps: NDArray[np.float64],
                         stationary: bool) -> EpochMotion:
    # ndarray methods rather than np.mean/np.cumsum/np.concatenate: on 10 samples their
    # Python wrappers cost more than the arithmetic (same results; see docs/benchmarks.md)
    n_windows = speed_mps.size // WINDOW_SAMPLES
    step = (rate_rps * GRID_DT_S).reshape(n_windows, WINDOW_SAMPLES)
    # grid samples sit at the middle of their 10 ms slots (midpoint rule), so a sample's
    # heading relative to its window's start is the steps before it plus half its own
    psi_in_window = step.cumsum(axis=1) - 0.5 * step
    window_total = step.sum(axis=1)
    window_start = np.zeros(n_windows)
    window_start[1:] = window_total[:-1].cumsum()
    features = np.empty((n_windows, WINDOW_SAMPLES, FEATURES_PER_SAMPLE))
    features[:, :, 0] = speed_mps.reshape(n_windows, WINDOW_SAMPLES)
    features[:, :, 1] = np.cos(psi_in_window)
    features[:, :, 2] = np.sin(psi_in_window)
    features[:, :, 3] = GRID_DT_S
    return EpochMotion(
        features=features.reshape(n_windows, WINDOW_SAMPLES * FEATURES_PER_SAMPLE),
        window_heading_rad=window_start,
        heading_change_rad=float(window_total.sum()),
        speed_mps=float(speed_mps.sum() / speed_mps.size),
        duration_s=speed_mps.size * GRID_DT_S,
        stationary=stationary,
    )
