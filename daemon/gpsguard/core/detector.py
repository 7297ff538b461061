"""The paper's detector: static thresholds, then the adaptive DBSCAN of Algorithm 1.

Per GPS epoch it takes the displacement error |d_gps − d_pred| and the speed error
|v_gps − v_sensor|. Above a static threshold the epoch is an anomaly, typed as overshoot,
stop or turn-by-turn; below, Algorithm 1 decides: with the recursive mean μ and standard
deviation σ of clean errors and ε = k·σ (k = 5), an error whose deviation |x − μ| exceeds
ε is an anomaly (a small biased step), and only non-anomalous errors update n, μ and σ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

JUMP_SCORE = 3.0
"""A disagreement this many times the static thresholds, appearing at once, is a step."""


class AttackType(IntEnum):
    """Attack classes; the values are the ones sent in GPSGUARD_ALERT."""

    NONE = 0
    TURN_BY_TURN = 1
    STOP = 2
    OVERSHOOT = 3
    SMALL_BIAS = 4

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass(frozen=True)
class Calibration:
    """Thresholds and the adaptive detector's starting state, for one predictor."""

    displacement_threshold_m: float
    speed_threshold_mps: float
    mu0_m: float
    sigma0_m: float
    n0: int
    epsilon_sigmas: float = 5.0
    moving_speed_mps: float = 0.5
    """Below this a speed counts as 'shows no motion' for the overshoot/stop rules."""
    standstill_threshold_m: float = math.inf
    """Largest drift of the GPS from where a standing car stopped (inf: check off, as in
    the paper). See ``Monitor``: while the speedometer reads 0 the car cannot move."""
    standstill_motion_threshold_m: float = math.inf
    """Largest distance a standing car's fixes move over ``MonitorConfig``'s motion window
    (inf: check off). A speedometer at 0 allows only a crawl below its zero cut-off."""
    reference_baseline_m: float = 0.0
    """The heading/scale references learn from clean GPS displacement summed to this
    length (``ReferenceConfig.learn_baseline_m``); 0 = epoch by epoch (cm-level fixes)."""
    reference_noise_m: float = 0.0
    """Per-axis σ of the receiver's error in one displacement between fixes (from
    standstill); above 0 the references learn through a Kalman filter whose gain follows
    the receiver's error (``ReferenceConfig.receiver_noise_m``); 0 = fixed gains."""
    reference_wander_m2_s: float = 0.0
    """Variance per second the receiver's wandering error adds to a displacement, per axis
    (``ReferenceConfig.receiver_wander_m2_s``)."""
    step_revert_s: float = 0.0
    """Longest a clean position step took to jump back (a multipath jump of a consumer
    receiver), with margin; 0 = every step is an alarm at once (none seen in calibration).
    See ``Monitor``: the latched monitor holds a step's alarm back this long."""
    quantum_north_m: float = 0.0
    quantum_east_m: float = 0.0
    """The grid step (m) of the calibration drives' positions north and east, already in
    every figure above (0: not quantized); a receiver's own grid adds what lies beyond it
    (``core.quantum``)."""


class AdaptiveDbscan:
    """Algorithm 1: recursive n, μ, σ of the error; anomaly when |x − μ| > ε = k·σ.

    σ is the sample standard deviation, updated with Welford's recursion so that feeding
    the calibration errors one by one from an empty state gives exactly numpy's
    ``mean`` and ``std(ddof=1)``.
    """

    def __init__(self, mu: float, sigma: float, n: int, epsilon_sigmas: float = 5.0) -> None:
        self.n = n
        self.mu = mu
        self._m2 = sigma * sigma * max(n - 1, 0)
        self.epsilon_sigmas = epsilon_sigmas

    @property
    def sigma(self) -> float:
        return math.sqrt(self._m2 / (self.n - 1)) if self.n > 1 else 0.0

    @property
    def epsilon(self) -> float:
        return self.epsilon_sigmas * self.sigma

    def deviation(self, x: float) -> float:
        return abs(x - self.mu)

    def is_anomaly(self, x: float) -> bool:
        return self.deviation(x) > self.epsilon

    def learn(self, x: float) -> None:
        """Fold a non-anomalous error into n, μ and σ."""
        self.n += 1
        delta = x - self.mu
        self.mu += delta / self.n
        self._m2 += delta * (x - self.mu)

    def restore(self, n: int, mu: float, sigma: float) -> None:
        """Continue from a saved (n, μ, σ), e.g. after a restart."""
        self.n = n
        self.mu = mu
        self._m2 = sigma * sigma * max(n - 1, 0)

    def state(self) -> tuple[int, float, float]:
        return self.n, self.mu, self.sigma


@dataclass(frozen=True)
class Errors:
    """One epoch's comparison of GPS against the vehicle's own sensors."""

    displacement_m: float
    speed_mps: float
    gps_speed_mps: float
    sensor_speed_mps: float
    gps_en: tuple[float, float]
    predicted_en: tuple[float, float]
    standstill_offset_m: float = 0.0
    """Distance of the fix from the standstill anchor (0 when the car is not standing)."""
    standstill_motion_m: float = 0.0
    """Distance the standing car's fixes moved over the motion window (0 when not judged)."""


@dataclass(frozen=True)
class Decision:
    """The detector's answer for one epoch."""

    attack: AttackType
    score: float
    """Continuous score: 1.0 is where a threshold is reached (for ROC curves)."""
    epsilon_m: float
    deviation_m: float
    static: bool
    """True when a static threshold (not the adaptive one) was exceeded."""
    by_motion: bool = False
    """True when a displacement or speed check (not only the standstill one) fired."""

    @property
    def anomalous(self) -> bool:
        return self.attack is not AttackType.NONE


class Detector:
    """Static thresholds, then (unless ``adaptive`` is off) Algorithm 1.

    ``paper_types`` keeps the paper's rules: a static anomaly is overshoot, stop or
    turn-by-turn, an adaptive one is small-bias. Otherwise every anomaly is typed by the
    shape of the disagreement (see ``_classify``), so an attack is named right from the
    first epoch that flags it, whichever check fires first.
    """

    def __init__(self, calibration: Calibration, adaptive: bool = True,
                 paper_types: bool = False) -> None:
        self.calibration = calibration
        self.adaptive = adaptive
        self.paper_types = paper_types
        self.dbscan = AdaptiveDbscan(calibration.mu0_m, calibration.sigma0_m, calibration.n0,
                                     calibration.epsilon_sigmas)

    def decide(self, e: Errors, learn: bool = True) -> Decision:
        """Judge one epoch; a clean epoch updates Algorithm 1's state unless ``learn`` is off."""
        cal = self.calibration
        eps = self.dbscan.epsilon
        dev = self.dbscan.deviation(e.displacement_m)
        motion_score = max(e.displacement_m / cal.displacement_threshold_m,
                           e.speed_mps / cal.speed_threshold_mps)
        static_score = max(motion_score, e.standstill_offset_m / cal.standstill_threshold_m,
                           e.standstill_motion_m / cal.standstill_motion_threshold_m)
        adaptive_score = dev / eps if self.adaptive and eps > 0 else 0.0
        score = max(static_score, adaptive_score)
        by_motion = max(motion_score, adaptive_score) > 1.0
        if static_score > 1.0:
            return Decision(self._classify(e, motion_score), score, eps, dev, True, by_motion)
        if adaptive_score > 1.0:
            attack = AttackType.SMALL_BIAS if self.paper_types else self._classify(e, motion_score)
            return Decision(attack, score, eps, dev, False, by_motion)
        if self.adaptive and learn:
            self.dbscan.learn(e.displacement_m)
        return Decision(AttackType.NONE, score, eps, dev, static=False)

    def _classify(self, e: Errors, motion_score: float) -> AttackType:
        cal = self.calibration
        if (e.standstill_offset_m > cal.standstill_threshold_m
                or e.standstill_motion_m > cal.standstill_motion_threshold_m):
            return AttackType.STOP
        if self.paper_types:
            by_speed = speed_type(e.gps_speed_mps, e.sensor_speed_mps, cal.moving_speed_mps)
            return by_speed if by_speed is not AttackType.NONE else AttackType.TURN_BY_TURN
        # a turn-by-turn ramps in, so it is first flagged barely over a threshold; a
        # sideways step that is at once several times over one is a biased step
        return classify(e.gps_en, e.predicted_en, e.displacement_m, e.gps_speed_mps,
                        e.sensor_speed_mps, cal.moving_speed_mps,
                        turn_possible=motion_score < JUMP_SCORE)


def speed_type(gps_speed_mps: float, sensor_speed_mps: float, moving_mps: float) -> AttackType:
    """Overshoot when the GPS shows no motion and the car moves, stop the other way round
    (NONE: both or neither move)."""
    if gps_speed_mps < moving_mps <= sensor_speed_mps:
        return AttackType.OVERSHOOT
    if sensor_speed_mps < moving_mps <= gps_speed_mps:
        return AttackType.STOP
    return AttackType.NONE


def classify(gps_en: tuple[float, float], reference_en: tuple[float, float], error_m: float,
             gps_speed_mps: float, sensor_speed_mps: float, moving_mps: float,
             turn_possible: bool) -> AttackType:
    """The one shape classifier, for one epoch's disagreement or a horizon's: the GPS
    displacement ``gps_en`` against the car's own ``reference_en`` (m), ``error_m`` apart.
    By the speeds first (``speed_type``); then a turn keeps the length and changes the
    direction (if ``turn_possible``), an overshoot keeps the direction and shortens the
    length, and anything else is a biased step."""
    by_speed = speed_type(gps_speed_mps, sensor_speed_mps, moving_mps)
    if by_speed is not AttackType.NONE:
        return by_speed
    gps_len = math.hypot(*gps_en)
    reference_len = math.hypot(*reference_en)
    longer = gps_len - reference_len
    if (turn_possible and gps_len > 0 and reference_len > 0
            and abs(longer) <= 0.25 * error_m):
        return AttackType.TURN_BY_TURN
    if longer < -0.75 * error_m:
        return AttackType.OVERSHOOT
    return AttackType.SMALL_BIAS
