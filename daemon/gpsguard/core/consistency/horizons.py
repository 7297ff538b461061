"""The horizons: the GPS displacement since a remembered fix against the dead-reckoned one.

At each fix, for each horizon of the calibration (10 s and 60 s), the GPS displacement
since the newest remembered fix at least one horizon old (``Anchors``) is compared with the
slow reference's dead-reckoned one. The expected error of the comparison grows, per axis, as

    σ² = 2·σ_gps² + (σ_d · d)² + (σ_b · L)²

with d the distance driven since the remembered fix (odometer scale and heading errors grow
with it), L = ∫ v·(t − t_fix) dt the lever of a residual gyro bias σ_b (rad/s; a bias
turns the track, the lateral error grows with distance × time), and σ_gps the fix noise
(``ErrorModel``). A fix is judged by the normalised residual z = |r| / σ of each horizon
against a calibrated threshold (that of the longest horizon not older than the fix
compared with: after a gap, or during an alarm, that fix is older than its horizon), plus
a CUSUM S ← max(0, S + z − k) per horizon (``cusum_step``), so a small but persistent
excess accumulates.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

from gpsguard.core.consistency.models import TIME_SLACK_S, HorizonLimits

MIN_KEPT_ANCHORS = 64
"""Remembered fixes older than needed are dropped only once there are more than this."""


def cusum_step(cusum: float, z: float, slack: float) -> float:
    """One step of a one-sided CUSUM: S ← max(0, S + z − k)."""
    return max(0.0, cusum + z - slack)


@dataclass(frozen=True)
class HorizonResult:
    horizon_s: float
    age_s: float
    residual_m: float
    sigma_m: float
    distance_m: float
    lever_m_s: float
    z: float
    cusum: float
    z_threshold: float
    """The threshold z is held to: that of the longest horizon not older than the fix
    compared with (after a gap or during an alarm that fix is older than the horizon)."""
    gps_en: tuple[float, float] = (0.0, 0.0)
    """GPS displacement since the fix compared with (m)."""
    dead_reckoned_en: tuple[float, float] = (0.0, 0.0)
    across_gap: bool = False
    """The fix compared with is from before a GPS gap, or from the ``gap_settle_s`` after
    one the car drove through (σ includes ``gap_sigma_factor``)."""
    along_residual_m: float = math.nan
    """GPS along-track distance less the odometer's, scaled (NaN: not compared)."""
    odometer_m: float = 0.0
    """The odometer's distance since the fix compared with (unscaled, m)."""
    learnt_m: float = 0.0
    """The distance the odometer scale has been learnt over (m)."""
    along_z: float = 0.0
    """|along_residual_m| over its σ, the calibrated one × ``along_level`` (0: not compared)."""
    along_level: float = 1.0
    """This drive's along-track error level against the calibration drives' (``AlongLevel``)."""
    along_threshold: float = math.inf
    along_persistent: bool = False
    """``along_z`` has been over ``along_threshold`` for the model's ``persist_s``: only
    then does it count in the score over 1 (until then its share is at most 1)."""


@dataclass(frozen=True)
class ConsistencyResult:
    """One fix judged over every horizon that has an anchor old enough."""

    horizons: tuple[HorizonResult, ...]
    score: float
    """max over horizons of z / z_threshold, S / h and the along-track score; above 1 is
    an alarm."""
    horizon_s: float
    """The horizon that gave the score (0 when none could be judged)."""
    test: str = ""
    """The test that gave the score: ``z``, ``cusum`` or ``along-track`` ("" = none)."""

    @property
    def alarm(self) -> bool:
        return self.score > 1.0

    @property
    def z(self) -> float:
        return max((h.z for h in self.horizons), default=0.0)

    @property
    def z_score(self) -> float:
        """max over horizons of z / z_threshold and of the along-track z over its
        threshold: the score without the CUSUMs' memory."""
        return max((max(h.z / h.z_threshold, h.along_z / h.along_threshold)
                    for h in self.horizons), default=0.0)

    @property
    def along_z_score(self) -> float:
        """max over horizons of the along-track z over its threshold (0: none judged)."""
        return max((h.along_z / h.along_threshold for h in self.horizons), default=0.0)

    @property
    def residual_m(self) -> float:
        return max((h.residual_m for h in self.horizons), default=0.0)


@dataclass(frozen=True)
class Anchor:
    """A remembered fix and the dead-reckoning sums at that moment."""

    t_s: float
    gps_east_m: float
    gps_north_m: float
    dr_east_m: float
    dr_north_m: float
    distance_m: float
    distance_time_m_s: float
    clock_s: float
    along_m: float = 0.0
    """GPS along-track distance summed since the drive's start (m)."""
    odometer_m: float = 0.0
    """Odometer distance summed since the drive's start (unscaled, m)."""


class Anchors:
    """The remembered fixes, oldest first: the newest at least the longest horizon old
    and everything after it."""

    def __init__(self, longest_s: float) -> None:
        self.longest_s = longest_s
        self._anchors: list[Anchor] = []
        self._times: list[float] = []

    def append(self, anchor: Anchor) -> None:
        self._anchors.append(anchor)
        self._times.append(anchor.t_s)
        k = bisect.bisect_right(self._times, anchor.t_s - self.longest_s) - 1
        if k > MIN_KEPT_ANCHORS:
            del self._anchors[:k]
            del self._times[:k]

    def at_least(self, age_s: float, t_s: float) -> Anchor | None:
        """The newest anchor at least ``age_s`` older than ``t_s`` (None: none that old)."""
        k = bisect.bisect_right(self._times, t_s - age_s + TIME_SLACK_S) - 1
        return self._anchors[k] if k >= 0 else None

    def oldest_within(self, age_s: float, t_s: float) -> Anchor:
        """The anchor ``age_s`` before ``t_s`` (the oldest if none is that old)."""
        k = bisect.bisect_right(self._times, t_s - age_s + TIME_SLACK_S) - 1
        return self._anchors[max(k, 0)]

    def clear(self) -> None:
        self._anchors.clear()
        self._times.clear()


class Horizons:
    """Every horizon's limits and CUSUM."""

    def __init__(self, limits: tuple[HorizonLimits, ...]) -> None:
        self.limits = limits
        self.longest_s = max((h.horizon_s for h in limits), default=0.0)
        self._by_length = sorted(limits, key=lambda h: h.horizon_s)
        self.cusum = [0.0] * len(limits)

    def thresholds(self, limits: HorizonLimits, age_s: float) -> tuple[float, float]:
        """(z, along-track) thresholds of a comparison with a fix ``age_s`` old: those of
        the longest horizon not older than it."""
        z_threshold, along_threshold = limits.z_threshold, limits.odometer_threshold
        for h in self._by_length:
            if h.horizon_s <= age_s + TIME_SLACK_S:
                z_threshold, along_threshold = h.z_threshold, h.odometer_threshold
        return z_threshold, along_threshold

    def add(self, i: int, z: float) -> float:
        """Horizon ``i``'s CUSUM after ``z``."""
        self.cusum[i] = cusum_step(self.cusum[i], z, self.limits[i].cusum_slack)
        return self.cusum[i]

    def clear(self) -> None:
        self.cusum = [0.0] * len(self.cusum)
