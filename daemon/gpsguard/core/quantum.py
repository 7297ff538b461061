"""Position quantization in the error model: a receiver whose positions sit on a grid.

A position rounded to a grid of step q (m, per axis) carries a uniform error of ±q/2: of
variance q²/12 per fix, 2·q²/12 in a displacement between two fixes, and bounded — a
displacement's error gains at most q per axis, its length at most ``bound_m`` = |(q_n, q_e)|.
Every tolerance that comes from the per-fix noise takes it in (``quantized_calibration``,
``quantized_consistency``):

- the variances, for the checks that judge in σ: the horizons' and the latched track's
  per-fix noise (``ErrorModel.gps_noise_m``), the along-track check's (``OdometerModel``),
  the learning reference's filter (``Calibration.reference_noise_m``);
- the bound, for the checks that judge a calibrated extreme of the clean errors (the static
  displacement, speed and standstill thresholds): the quantization is not one more Gaussian
  there but at most ``bound_m`` on top of the clean error, so a threshold T the clean errors
  pass with the calibrated rate becomes T + bound, and the rate holds whatever the
  quantization does (the speed: bound over the fix interval). A step of one quantum is then
  no multipath jump either: the jump test follows the displacement threshold, the step
  hold's tolerance that and the adaptive check's μ0 + ε0;
- the moments, for the adaptive check (Algorithm 1), whose state *is* the mean μ and σ of
  the displacement error's length and which learns them from every clean fix: it starts
  from what the grid adds to them (``error_moments``), so it need not learn the grid first.

The calibration drives' own grid (``Calibration.quantum_north_m``/``quantum_east_m``) is in
the figures already; only what lies beyond it is added (``PositionQuantum.beyond``), per axis
as the variance that remains, q' = √(q² − q_cal²). Pure: numbers in, numbers out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from gpsguard.core.consistency import ConsistencyCalibration
from gpsguard.core.detector import Calibration

UNIFORM_VARIANCE = 1.0 / 12.0
"""Var of a uniform error over a step of 1."""
SAME_GRID = 0.01
"""A grid this close (relative) to the calibration's is the same one: a step east of 1e-4°
changes by 1 % over some 60 km north or south at mid latitudes."""


@dataclass(frozen=True)
class PositionQuantum:
    """The step (m) of a receiver's position grid north and east at its latitude (0: that
    axis is not quantized), and its fix interval (s) for the speed check."""

    north_m: float
    east_m: float
    fix_interval_s: float

    @property
    def fix_variance_m2(self) -> float:
        """Per-axis variance of one fix's quantization error (m²), of the coarser axis: the
        error model is isotropic, so it takes the larger one."""
        return max(self.north_m, self.east_m) ** 2 * UNIFORM_VARIANCE

    @property
    def sigma_m(self) -> tuple[float, float]:
        """σ = q/√12 north and east (m)."""
        return (self.north_m * math.sqrt(UNIFORM_VARIANCE),
                self.east_m * math.sqrt(UNIFORM_VARIANCE))

    @property
    def bound_m(self) -> float:
        """Largest error the grid adds to a displacement between two fixes (m)."""
        return math.hypot(self.north_m, self.east_m)

    def beyond(self, north_seen_m: float, east_seen_m: float) -> PositionQuantum | None:
        """What this grid adds beyond one already in a calibration (None: nothing); an axis
        within ``SAME_GRID`` of the calibration's is on the same grid."""
        north, east = (math.sqrt(q ** 2 - seen ** 2) if q > seen * (1.0 + SAME_GRID) else 0.0
                       for q, seen in ((self.north_m, north_seen_m), (self.east_m, east_seen_m)))
        if north == 0.0 and east == 0.0:
            return None
        return PositionQuantum(north, east, self.fix_interval_s)


TRIANGLE_POINTS = 24
"""Quantiles per axis the displacement's quantization error (triangular on ±q) is taken at."""
HERMITE_POINTS = 8
"""Gauss–Hermite nodes per axis for the clean error."""


def _length_moments(clean_var_m2: float, quantum: PositionQuantum) -> tuple[float, float]:
    """Mean and second moment of |e + u| (m, m²): e a clean displacement error, isotropic
    Gaussian of ``clean_var_m2`` per axis; u the quantization error of a displacement (per
    axis the difference of two uniform errors: triangular on ±q)."""
    p = (np.arange(TRIANGLE_POINTS) + 0.5) / TRIANGLE_POINTS
    unit = np.where(p <= 0.5, np.sqrt(2.0 * p) - 1.0, 1.0 - np.sqrt(2.0 * (1.0 - p)))
    nodes, weights = np.polynomial.hermite_e.hermegauss(HERMITE_POINTS)
    weights = weights / weights.sum()
    sd = math.sqrt(clean_var_m2)
    e_n, e_e = np.meshgrid(sd * nodes, sd * nodes, indexing="ij")
    w = np.outer(weights, weights)
    u_n, u_e = quantum.north_m * unit, quantum.east_m * unit
    n = e_n[None, None] + u_n[:, None, None, None]
    e = e_e[None, None] + u_e[None, :, None, None]
    mean = float(np.mean(np.sum(w * np.hypot(n, e), axis=(2, 3))))
    second = 2.0 * clean_var_m2 + (quantum.north_m ** 2 + quantum.east_m ** 2) / 6.0
    return mean, second


def error_moments(mu0_m: float, sigma0_m: float, quantum: PositionQuantum
                  ) -> tuple[float, float]:
    """The adaptive check's starting μ and σ (m) for fixes on ``quantum``'s grid: the
    calibrated μ0 and σ0 plus what the grid adds to the mean and the variance of the
    displacement error's length, for a Gaussian clean error of the calibrated second
    moment μ0² + σ0² (so nothing is added without a grid)."""
    clean_var = (mu0_m ** 2 + sigma0_m ** 2) / 2.0
    none = PositionQuantum(0.0, 0.0, quantum.fix_interval_s)
    mean0, second0 = _length_moments(clean_var, none)
    mean, second = _length_moments(clean_var, quantum)
    variance = sigma0_m ** 2 + (second - mean ** 2) - (second0 - mean0 ** 2)
    return mu0_m + mean - mean0, math.sqrt(max(variance, sigma0_m ** 2))


def quantized_calibration(cal: Calibration, quantum: PositionQuantum) -> Calibration:
    """``cal``'s thresholds with ``quantum`` carried in (the module docstring)."""
    bound = quantum.bound_m
    mu0, sigma0 = error_moments(cal.mu0_m, cal.sigma0_m, quantum)
    # two fixes' quantization errors in one displacement; 0 stays 0 (fixed gains, no filter)
    noise = (math.sqrt(cal.reference_noise_m ** 2 + 2.0 * quantum.fix_variance_m2)
             if cal.reference_noise_m > 0 else 0.0)
    return replace(
        cal,
        displacement_threshold_m=cal.displacement_threshold_m + bound,
        speed_threshold_mps=cal.speed_threshold_mps + bound / quantum.fix_interval_s,
        mu0_m=mu0, sigma0_m=sigma0,
        standstill_threshold_m=cal.standstill_threshold_m + bound,
        standstill_motion_threshold_m=cal.standstill_motion_threshold_m + bound,
        reference_noise_m=noise)


def quantized_consistency(consistency: ConsistencyCalibration,
                          quantum: PositionQuantum) -> ConsistencyCalibration:
    """``consistency``'s error models with each fix's quantization variance added."""
    variance = quantum.fix_variance_m2
    odometer = consistency.odometer
    if odometer is not None:
        # along the track, a displacement between two fixes: two fixes' errors
        odometer = replace(odometer, noise_m=math.sqrt(odometer.noise_m ** 2 + 2.0 * variance))
    return replace(consistency, model=consistency.model.with_fix_variance(variance),
                   odometer=odometer)
