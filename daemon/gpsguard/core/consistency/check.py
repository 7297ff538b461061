"""Multi-horizon consistency: is the GPS still where the car's own sensors put it?

The per-epoch checks compare one displacement at a time, so a spoofer who moves the
position by less than ε per epoch (a slow drift), or who simply keeps an offset once it is
in place, is never seen. Worse, the odometry reference learns heading and scale from
clean-looking epochs, so a slow drift drags the prediction along with it.

Here the car is dead-reckoned with the check's own, several times slower copy of the
odometry reference (it pulls its heading toward the GPS by at most 0.3 deg/s, against the
monitor's 1 deg/s, and learns only from fixes the check trusts), and every fix that raises
no alarm is remembered; each fix is compared with them over every horizon (``horizons``)
and along the track against the odometer (``along``). A drift is seen before the slow
reference can absorb it; during an alarm no fix is remembered, so the comparison reaches
back to the last clean fix.

A comparison with a fix from before the latest GPS gap (a tunnel: dead reckoning for a
minute or more with nothing learnt) has σ × ``ErrorModel.gap_sigma_factor`` (calibrated;
1 for a receiver that never lost its fixes on the calibration drives), and so does one with
a fix from the first ``gap_settle_s`` after a gap the car drove through: the slow
reference's heading is still turning back from the gyro's error over the tunnel then.

For ``warmup_s`` (30 s) after the heading is first known (at the start, or after it was
lost) the slow reference follows the monitor's and nothing is judged: the per-epoch checks
alone guard that stretch.

A fix is remembered when it raises no alarm (none latched, the per-epoch checks clean,
every horizon's score at most 1); it teaches the slow reference only when every score is
also below ``trust_fraction`` (see ``Monitor``). The latched track (``track``) is what a
latched alarm clears against: the GPS agrees with it, while every horizon's z, still
comparing with the fixes from before the alarm, is below ``clear_z`` × its threshold (a
drift that goes on keeps the slow reference's comparison failing) — for ``agree_s``
seconds (see ``Monitor``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.consistency.along import AlongLevel, AlongTrack, OdometerScale
from gpsguard.core.consistency.horizons import (
    Anchor,
    Anchors,
    ConsistencyResult,
    HorizonResult,
    Horizons,
)
from gpsguard.core.consistency.models import (
    ConsistencyCalibration,
    ConsistencyConfig,
    HorizonLimits,
)
from gpsguard.core.consistency.track import LatchedTrack
from gpsguard.core.reference import OdometryReference, ReferenceConfig

SLOW_REFERENCE = ReferenceConfig(heading_gain=0.01, max_heading_rate_dps=0.3, bias_gain=0.0005,
                                 scale_gain=0.0005)
"""The consistency check's own reference: several times slower than the monitor's, so a
drift is mostly seen before it is absorbed (a heading pull of at most 0.3 deg/s)."""


@dataclass
class DeadReckoning:
    """The slow reference's dead-reckoning sums since the drive's start."""

    east_m: float = 0.0
    north_m: float = 0.0
    distance_m: float = 0.0
    distance_time_m_s: float = 0.0
    """∫ d·t: with ``distance_m`` and an anchor's sums, the lever ∫ v·(t − t_fix) dt."""
    clock_s: float = 0.0

    def add(self, de: float, dn: float, duration_s: float) -> None:
        self.east_m += de
        self.north_m += dn
        d = math.hypot(de, dn)
        self.distance_m += d
        self.distance_time_m_s += d * (self.clock_s + 0.5 * duration_s)


@dataclass
class GpsGaps:
    """When the GPS was last lost, and which fixes count as from before that gap."""

    last_fix_s: float = -math.inf
    """Time of the last fix judged (a gap ends when the next is far later)."""
    last_fix_distance_m: float = 0.0
    gap_fix_s: float = -math.inf
    """Time of the last fix before the latest GPS gap."""
    settled_s: float = -math.inf
    """Fixes before this time count as from before the latest gap (``gap_settle_s``)."""

    def on_judge(self, t_s: float, max_gap_s: float, distance_m: float,
                 settle_s: float) -> None:
        if t_s - self.last_fix_s > max_gap_s:
            self.gap_fix_s = self.last_fix_s
            if distance_m > self.last_fix_distance_m and self.last_fix_s > -math.inf:
                self.settled_s = t_s + settle_s  # driven through

    def on_fix(self, t_s: float, distance_m: float) -> None:
        self.last_fix_s = t_s
        self.last_fix_distance_m = distance_m


class ConsistencyCheck:
    """The slow reference's dead-reckoning, remembered fixes per horizon, z and CUSUM
    tests, the along-track check and the latched track."""

    def __init__(self, calibration: ConsistencyCalibration,
                 config: ConsistencyConfig | None = None,
                 reference: ReferenceConfig = SLOW_REFERENCE) -> None:
        self.calibration = calibration
        self.config = config or ConsistencyConfig()
        self.reference = OdometryReference(reference)
        self.track: LatchedTrack | None = None
        self.horizons = Horizons(calibration.horizons)
        self.anchors = Anchors(self.horizons.longest_s)
        self.along = AlongTrack(calibration, self.config, self.horizons.longest_s)
        self.dead_reckoned = DeadReckoning()
        self.gaps = GpsGaps()
        self._pending = [0.0, 0.0]
        """The slow reference's displacement since the last fix (what it learns against)."""
        self._pending_s = 0.0
        self._last_fix: tuple[float, float] | None = None
        self._warm_s = 0.0

    @property
    def odometer(self) -> OdometerScale:
        return self.along.odometer

    @property
    def levels(self) -> list[AlongLevel]:
        """Every horizon's along-track level (``AlongTrack.levels``)."""
        return self.along.levels

    @property
    def warming_up(self) -> bool:
        return not self.reference.heading_known or self._warm_s < self.config.warmup_s

    def advance(self, main: OdometryReference, window_heading_rad: NDArray[np.float64],
                body_disp_m: NDArray[np.float64], heading_change_rad: float, duration_s: float,
                stationary: bool, predicted_en: tuple[float, float],
                odometer_m: float = 0.0) -> None:
        """One epoch of motion; ``predicted_en`` is the monitor's own prediction (its
        reference, ``main``, initialises this one's heading when it knows its own; its
        direction is the along-track one), ``odometer_m`` the speedometer's distance."""
        ref = self.reference
        self.along.advance(odometer_m, predicted_en)
        if not ref.heading_known and main.heading_known:
            ref.heading_known = True
            self._warm_s = 0.0
        if ref.heading_known and self._warm_s < self.config.warmup_s:
            ref.follow(main)
            self._warm_s += duration_s
            if self._warm_s >= self.config.warmup_s:
                self.anchors.clear()  # remembered while following the monitor's
        if ref.heading_known:
            de, dn = ref.predict_en(window_heading_rad, body_disp_m)
            self.dead_reckoned.add(de, dn, duration_s)
            self._pending[0] += de
            self._pending[1] += dn
        ref.advance(heading_change_rad, duration_s, stationary)
        self.dead_reckoned.clock_s += duration_s
        self._pending_s += duration_s
        if self.track is not None:
            self.track.advance(predicted_en, duration_s)

    def judge(self, t_s: float, east_m: float, north_m: float,
              max_gap_s: float = math.inf) -> ConsistencyResult:
        """Compare a fix with the trusted fix one horizon back; updates the CUSUMs. A fix
        more than ``max_gap_s`` after the previous one ends a GPS gap."""
        self.gaps.on_judge(t_s, max_gap_s, self.dead_reckoned.distance_m,
                           self.config.gap_settle_s)
        along_now = self.along.sum_to(t_s, east_m, north_m, max_gap_s)
        if self.warming_up:
            return ConsistencyResult((), 0.0, 0.0)
        judged: list[tuple[HorizonLimits, HorizonResult]] = []
        for i, limits in enumerate(self.horizons.limits):
            anchor = self.anchors.at_least(limits.horizon_s, t_s)
            if anchor is not None:
                judged.append((limits, self._compare(i, limits, anchor, t_s, east_m, north_m,
                                                     along_now)))
        return ConsistencyResult(tuple(h for _, h in judged), *_score(judged))

    def _compare(self, i: int, limits: HorizonLimits, a: Anchor, t_s: float, east_m: float,
                 north_m: float, along_now_m: float) -> HorizonResult:
        """Horizon ``i``'s comparison of the fix with ``a``."""
        dr = self.dead_reckoned
        gps = (east_m - a.gps_east_m, north_m - a.gps_north_m)
        dead_reckoned = (dr.east_m - a.dr_east_m, dr.north_m - a.dr_north_m)
        r = math.hypot(gps[0] - dead_reckoned[0], gps[1] - dead_reckoned[1])
        age = t_s - a.t_s
        z_threshold, along_threshold = self.horizons.thresholds(limits, age)
        d = dr.distance_m - a.distance_m
        lever = (dr.distance_time_m_s - a.distance_time_m_s) - a.clock_s * d
        model = self.calibration.model
        sigma = model.sigma_m(d, lever, age)
        across = a.t_s <= self.gaps.gap_fix_s
        gapped = across or a.t_s < self.gaps.settled_s
        if gapped:
            sigma *= model.gap_sigma_factor
        z = r / sigma
        cusum = self.horizons.add(i, z)
        along = self.along.compare(i, t_s, along_now_m, a.along_m, a.odometer_m, age, across,
                                   along_threshold)
        return HorizonResult(
            horizon_s=limits.horizon_s, age_s=age, residual_m=r, sigma_m=sigma, distance_m=d,
            lever_m_s=lever, z=z, cusum=cusum, z_threshold=z_threshold, gps_en=gps,
            dead_reckoned_en=dead_reckoned, across_gap=gapped,
            along_residual_m=along.residual_m, odometer_m=along.odometer_m,
            learnt_m=self.along.odometer.learnt_m, along_z=along.z, along_level=along.level,
            along_threshold=along_threshold, along_persistent=along.persistent)

    def on_fix(self, t_s: float, east_m: float, north_m: float, clean: bool, trusted: bool,
               max_gap_s: float) -> None:
        """After a fix was judged. A ``clean`` one (no alarm) is remembered for every
        horizon and restarts the track; a ``trusted`` one (clean with a low score) also
        teaches the slow reference and, once old enough, the odometer scale."""
        ref = self.reference
        self.along.on_fix(t_s, trusted, self.warming_up)
        if clean and ref.heading_known:
            if trusted and self._last_fix is not None and 0.0 < self._pending_s <= max_gap_s:
                gps = (east_m - self._last_fix[0], north_m - self._last_fix[1])
                ref.learn(gps, (self._pending[0], self._pending[1]), self._pending_s)
            dr = self.dead_reckoned
            self.anchors.append(Anchor(t_s, east_m, north_m, dr.east_m, dr.north_m,
                                       dr.distance_m, dr.distance_time_m_s, dr.clock_s,
                                       self.along.along_m, self.along.odometer_m))
            self.track = LatchedTrack(east_m, north_m)
        self._last_fix = (east_m, north_m)
        self.gaps.on_fix(t_s, self.dead_reckoned.distance_m)
        self._pending = [0.0, 0.0]
        self._pending_s = 0.0

    def latch(self, t_s: float, result: ConsistencyResult | None) -> None:
        """An alarm latched. Raised by the per-epoch checks (``result`` None) the track
        goes on from the last clean fix. Raised by this check, the track restarts where
        the slow reference puts the car, dead-reckoned from the fix the firing horizon
        compared with — a drift has already moved the last clean fix — and that
        comparison's own σ joins the tolerance."""
        self.along.latch()
        if result is None or not result.alarm:
            return
        fired = next(h for h in result.horizons if h.horizon_s == result.horizon_s)
        a = self.anchors.oldest_within(fired.age_s, t_s)
        dr = self.dead_reckoned
        self.track = LatchedTrack(a.gps_east_m + dr.east_m - a.dr_east_m,
                                  a.gps_north_m + dr.north_m - a.dr_north_m,
                                  base_sigma_m=fired.sigma_m)

    def track_agrees(self, east_m: float, north_m: float
                     ) -> tuple[bool, float, float, float, float] | None:
        """(agrees, residual m, tolerance m, bound m, age s) of a fix against the latched
        track (``LatchedTrack.agrees``); None when there is no track (no clean fix with a
        known heading before the alarm)."""
        if self.track is None:
            return None
        return (*self.track.agrees(east_m, north_m, self.calibration.model, self.config),
                self.track.age_s)

    def reanchor(self, main: OdometryReference) -> None:
        """The latch cleared: the remembered fixes span the attack; start afresh from the
        next, with the monitor's reference (it kept learning from clean displacements
        while this one, suspicious, did not)."""
        self.anchors.clear()
        self.horizons.clear()
        self.along.restart_persistence()
        ref = self.reference
        ref.heading_known = main.heading_known
        ref.follow(main)

    def reset(self) -> None:
        """Nothing since the last fix can be dead-reckoned (the CAN signals went stale)."""
        self.anchors.clear()
        self.horizons.clear()
        self.track = None
        self.reference.forget_heading()
        self._last_fix = None
        self._pending = [0.0, 0.0]
        self._pending_s = 0.0
        self.along.reset()


def _score(judged: list[tuple[HorizonLimits, HorizonResult]]) -> tuple[float, float, str]:
    """(score, horizon, test) of the worst test: z / z_threshold, S / h, and the along-track
    z over its threshold (at most 1 until it has persisted)."""
    score, worst, test = 0.0, 0.0, ""
    for limits, h in judged:
        s = h.z / h.z_threshold
        if s > score:
            score, worst, test = s, limits.horizon_s, "z"
        s = h.cusum / limits.cusum_threshold
        if s > score:
            score, worst, test = s, limits.horizon_s, "cusum"
        if h.along_z > 0.0:
            s = h.along_z / h.along_threshold
            if not h.along_persistent:
                s = min(s, 1.0)
            if s > score:
                score, worst, test = s, limits.horizon_s, "along-track"
    return score, worst, test
