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
  displacement, speed and standstill thresholds, the adaptive check's ε0): the quantization
  is not one more Gaussian there but at most ``bound_m`` on top of the clean error, so a
  threshold T the clean errors pass with the calibrated rate becomes T + bound, and the rate
  holds whatever the quantization does (the speed: bound over the fix interval). A step of
  one quantum is then no multipath jump either: the step hold's tolerance and the jump test
  follow the displacement threshold.

The calibration drives' own grid (``Calibration.quantum_north_m``/``quantum_east_m``) is in
the figures already; only what lies beyond it is added (``PositionQuantum.beyond``), per axis
as the variance that remains, q' = √(q² − q_cal²). Pure: numbers in, numbers out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from gpsguard.core.consistency import ConsistencyCalibration
from gpsguard.core.detector import Calibration

UNIFORM_VARIANCE = 1.0 / 12.0
"""Var of a uniform error over a step of 1."""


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
        """What this grid adds beyond one already in a calibration (None: nothing)."""
        north = math.sqrt(max(0.0, self.north_m ** 2 - north_seen_m ** 2))
        east = math.sqrt(max(0.0, self.east_m ** 2 - east_seen_m ** 2))
        if north == 0.0 and east == 0.0:
            return None
        return PositionQuantum(north, east, self.fix_interval_s)


def quantized_calibration(cal: Calibration, quantum: PositionQuantum) -> Calibration:
    """``cal``'s thresholds with ``quantum`` carried in (the module docstring)."""
    bound = quantum.bound_m
    # two fixes' quantization errors in one displacement; 0 stays 0 (fixed gains, no filter)
    noise = (math.sqrt(cal.reference_noise_m ** 2 + 2.0 * quantum.fix_variance_m2)
             if cal.reference_noise_m > 0 else 0.0)
    return replace(
        cal,
        displacement_threshold_m=cal.displacement_threshold_m + bound,
        speed_threshold_mps=cal.speed_threshold_mps + bound / quantum.fix_interval_s,
        sigma0_m=cal.sigma0_m + bound / cal.epsilon_sigmas,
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
