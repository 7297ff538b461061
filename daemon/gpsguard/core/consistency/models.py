"""The consistency check's calibration and tuning: the error models and every horizon's limits.

``ErrorModel`` is the expected error of a horizon comparison (see ``check``), fitted on clean
drives by ``gpsguard calibrate``; ``OdometerModel`` that of the along-track comparison
against the odometer (``along``); ``HorizonLimits`` each horizon's thresholds;
``ConsistencyConfig`` the check's own tuning, not calibrated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace


def wander_var_m2(sigma_m: float, tau_s: float, age_s: float) -> float:
    """Variance (m²) a first-order Gauss–Markov error of σ ``sigma_m`` and correlation time
    ``tau_s`` adds between two fixes ``age_s`` apart, 2·σ²·(1 − exp(−age/τ)); 0 = none."""
    if sigma_m <= 0.0 or tau_s <= 0.0:
        return 0.0
    return 2.0 * sigma_m ** 2 * -math.expm1(-age_s / tau_s)


TIME_SLACK_S = 0.05
"""How far two fix times may miss an exact age and still be that age apart: half a 0.1 s
epoch. Offline, fix times sit on the epoch grid; in the daemon they are epoch times on its
own clock, which the UTC mapping moves by about a millisecond, so a fix 10 s back may be
9.999 s back there — and must be found as offline finds it."""


@dataclass(frozen=True)
class ErrorModel:
    """Expected dead-reckoning error growth from an anchor (calibrated on clean drives)."""

    gps_noise_m: float
    """Per-axis σ of one fix's position noise (m)."""
    distance_sigma: float
    """σ of the position error per metre driven (odometer scale and heading errors)."""
    bias_sigma_rps: float
    """σ of the residual gyro bias (rad/s), times the lever ∫ v·(t − t0) dt."""
    track_distance_sigma: float
    """σ per metre driven of the latched track, dead-reckoned with the learning reference."""
    markov_sigma_m: float = 0.0
    """Per-axis σ of a slowly wandering fix error (a consumer receiver's first-order
    Gauss–Markov error: atmosphere, orbits, multipath background); 0 = none."""
    markov_tau_s: float = 0.0
    """Its correlation time (s): two fixes ``age`` apart differ by it with variance
    2·σ_m²·(1 − exp(−age/τ))."""

    gap_sigma_factor: float = 1.0
    """σ of a comparison with a fix from before a GPS gap (a tunnel: dead reckoning with
    no fix to learn from for a minute or more) is this many times the regular one."""

    def sigma_m(self, distance_m: float, lever_m_s: float, age_s: float = 0.0) -> float:
        return math.sqrt(2.0 * self.gps_noise_m ** 2 + self.markov_var_m2(age_s)
                         + (self.distance_sigma * distance_m) ** 2
                         + (self.bias_sigma_rps * lever_m_s) ** 2)

    def markov_var_m2(self, age_s: float) -> float:
        """Variance (m², per axis) the wandering error adds between fixes ``age_s`` apart."""
        return wander_var_m2(self.markov_sigma_m, self.markov_tau_s, age_s)

    def with_fix_variance(self, variance_m2: float) -> ErrorModel:
        """This model with ``variance_m2`` (m², per axis) more in every fix's error (a
        receiver's position quantization, ``core.quantum``)."""
        return replace(self, gps_noise_m=math.sqrt(self.gps_noise_m ** 2 + variance_m2))

    def track_sigma_m(self, distance_m: float) -> float:
        return math.sqrt(2.0 * self.gps_noise_m ** 2
                         + (self.track_distance_sigma * distance_m) ** 2)


@dataclass(frozen=True)
class OdometerModel:
    """Expected error of the along-track distance against the odometer (calibrated)."""

    noise_m: float
    """σ_0: the fixes' own error in a difference along the track (m)."""
    distance_sigma: float
    """σ_s: per metre of odometer distance (the speedometer's and the projection's errors)."""
    learn_var: float
    """q: the learnt scale's error, a variance per metre learnt over (m)."""
    persist_s: float = 0.0
    """A comparison counts only after it has been over its threshold this long."""
    wander_m: float = 0.0
    """σ_w: the receiver's wandering error along the track (m; 0 = none)."""
    wander_tau_s: float = 0.0
    """τ of that error (s; fitted as the error model's ``markov_tau_s`` is)."""

    def sigma_m(self, odometer_m: float, learnt_m: float, age_s: float) -> float:
        wander = wander_var_m2(self.wander_m, self.wander_tau_s, age_s)
        return math.sqrt(self.noise_m ** 2 + wander + (self.distance_sigma * odometer_m) ** 2
                         + self.learn_var * odometer_m ** 2 / learnt_m)


@dataclass(frozen=True)
class HorizonLimits:
    """Thresholds of one horizon: on z, and the CUSUM's slack k and decision level h."""

    horizon_s: float
    z_threshold: float
    cusum_slack: float
    cusum_threshold: float
    odometer_threshold: float = math.inf
    """On the along-track z against the odometer (inf: not judged)."""
    odometer_mean_z2: float = 0.0
    """The calibration drives' mean along-track z², each z² at most 1: the prior of each
    drive's own level (``AlongLevel``; 0: none, the calibrated σ as it is)."""


@dataclass(frozen=True)
class ConsistencyCalibration:
    """The error model and every horizon's limits, as stored in the calibration file."""

    model: ErrorModel
    horizons: tuple[HorizonLimits, ...]
    odometer: OdometerModel | None = None
    """The along-track check against the odometer (None: off, as in older files)."""


@dataclass(frozen=True)
class ConsistencyConfig:
    warmup_s: float = 30.0
    """After the heading is first known the slow reference follows the monitor's for this
    long and nothing is judged: a heading learnt from a few metres of GPS at speed is off
    by a degree or two, more than the slow reference may correct at once."""
    gap_settle_s: float = 30.0
    """After a GPS gap the car drove through, comparisons with the fixes of this long
    get ``ErrorModel.gap_sigma_factor`` too, as those with fixes from before the gap do:
    through a tunnel the slow reference's heading turned with the gyro alone, and at its
    pull of at most 0.3 deg/s it takes tens of seconds to correct, so those fixes are
    dead-reckoned from with the heading still off."""
    trust_fraction: float = 1.0
    """A clean fix teaches the slow reference only while every horizon's score is below this."""
    level_prior_n: float = 600.0
    """A drive's along-track error level starts as the calibration drives' and that counts
    as this many comparisons (a minute of 10 Hz fixes)."""
    level_memory_n: float = 6000.0
    """…and its comparisons are remembered with this weight (ten minutes of 10 Hz fixes):
    a receiver's error changes with the sky it sees."""
    level_floor: float = 0.3
    """The along-track σ never falls below this fraction of the calibrated one."""
    agree_s: float = 3.0
    """A latched alarm clears after the GPS agrees with the track for this long."""
    clear_sigmas: float = 3.0
    """Agreement: the GPS within this many σ of the latched track's expected error."""
    clear_z: float = 3.0
    """…while every horizon's z is below this many times its threshold: the slow reference,
    frozen since the alarm, is compared with fixes from before it, and a drift that goes
    on keeps failing that for a while; a genuine return passes it even after a long alarm,
    where the frozen reference is off by tens of metres."""
    clear_fraction: float = 0.5
    """…but never more than this fraction of the largest disagreement seen while latched
    (nor less than ``clear_sigmas`` × the fix noise): the track's expected error grows
    with distance, and a held offset must not end up inside it — the GPS has to come back."""


