"""Multi-horizon consistency: is the GPS still where the car's own sensors put it?

The per-epoch checks compare one displacement at a time, so a spoofer who moves the
position by less than ε per epoch (a slow drift), or who simply keeps an offset once it is
in place, is never seen. Worse, the odometry reference learns heading and scale from
clean-looking epochs, so a slow drift drags the prediction along with it.

Here the car is dead-reckoned with the check's own, several times slower copy of the
odometry reference (it pulls its heading toward the GPS by at most 0.3 deg/s, against the
monitor's 1 deg/s, and learns only from fixes the check trusts), and every fix that raises
no alarm is remembered. At each fix, for each horizon of the calibration (10 s and 60 s), the
GPS displacement since the newest remembered fix at least one horizon old is compared
with the dead-reckoned one. A drift is seen before the slow reference can absorb it;
during an alarm no fix is remembered, so the comparison reaches back to the last clean
fix. The expected error of the comparison grows, per axis, as

    σ² = 2·σ_gps² + (σ_d · d)² + (σ_b · L)²

with d the distance driven since the trusted fix (odometer scale and heading errors grow
with it), L = ∫ v·(t − t_fix) dt the lever of a residual gyro bias σ_b (rad/s; a bias
turns the track, the lateral error grows with distance × time), and σ_gps the fix noise; all
three are calibrated on clean drives (``gpsguard calibrate``). A fix is judged by the
normalised residual z = |r| / σ of each horizon against a calibrated threshold (that of
the longest horizon not older than the fix compared with: after a gap, or during an alarm,
that fix is older than its horizon), plus a
CUSUM S ← max(0, S + z − k) per horizon, so a small but persistent excess accumulates.

Each comparison also checks the along-track distance against the wheel odometer
(``OdometerModel``; on when the calibration has it): the GPS step of every fix since the
one compared with, projected on the monitor's predicted direction (a heading 3° off
shortens it by 0.14 %; a standing car's on the last direction driven, so that each fix's
noise cancels in the sum), summed, against the speedometer's distance times a scale learnt
(``OdometerScale``) from trusted fixes once they are older than the longest horizon (from
the distance between one trusted fix and the next, every fix between counted, never at a
standstill). A
tyre's scale does not change in minutes, so it need not follow the GPS the way the
references' heading and scale must (a gyro bias wanders): a drift's along-track part shows
in full where the slow reference absorbs most of it. Its expected error, in that one
axis, is

    σ_a² = σ_0² + 2·σ_w²·(1 − exp(−a/τ)) + (σ_s · D)² + q · D² / D_learnt

(D the odometer distance of the comparison, D_learnt the distance the scale was learnt
over, a the age of the fix compared with, τ the receiver's wandering error's), for a
receiver with a wandering error times the drive's own level (``AlongLevel``: the
calibration covers its worst receiver, a drive's is often quieter). A
comparison counts only once its z has been over its threshold for ``persist_s`` (the
calibration's longest multipath step: a jump lasts seconds, a drift goes on); a latch
clears only once every along-track z is under its threshold (the scale is learnt, not
frozen, so no wider clearing bound is needed). Comparisons across a GPS gap, and those
before the scale has been learnt over ``ODOMETER_MIN_LEARNT_M``, are not made.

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
also below ``trust_fraction`` (see ``Monitor``).

A *track* is also dead-reckoned with the monitor's own predictions from the last clean
fix. When this check raises the alarm, the track restarts where the slow reference puts
the car, dead-reckoned from the fix the firing horizon compared with (a drift has already
moved the last clean fix); while latched, the monitor's reference
keeps learning from displacements the per-epoch checks find clean (a held offset does not
disturb them); the alarm clears once the GPS agrees with that track within
``clear_sigmas`` of its expected error — but at most ``clear_fraction`` of the largest
disagreement seen while latched, and at least ``clear_sigmas`` × the fix noise (or the
σ of the track's start) — while
every horizon's z, still comparing with the fixes from before the alarm, is below
``clear_z`` × its threshold (a drift that goes on keeps the slow reference's comparison
failing) — for
``agree_s`` seconds (see ``Monitor``).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.reference import OdometryReference, ReferenceConfig


def wander_var_m2(sigma_m: float, tau_s: float, age_s: float) -> float:
    """Variance (m²) a first-order Gauss–Markov error of σ ``sigma_m`` and correlation time
    ``tau_s`` adds between two fixes ``age_s`` apart, 2·σ²·(1 − exp(−age/τ)); 0 = none."""
    if sigma_m <= 0.0 or tau_s <= 0.0:
        return 0.0
    return 2.0 * sigma_m ** 2 * -math.expm1(-age_s / tau_s)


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
    through a tunnel the slow reference's heading turned with the gyro alone (up to 7
    degrees after 100 s on 41 consumer tunnels), and at its pull of at most 0.3 deg/s
    that takes over 20 s to correct, so those fixes are dead-reckoned from with the
    heading still off."""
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


SLOW_REFERENCE = ReferenceConfig(heading_gain=0.01, max_heading_rate_dps=0.3, bias_gain=0.0005,
                                 scale_gain=0.0005)
"""The consistency check's own reference: several times slower than the monitor's, so a
drift is mostly seen before it is absorbed (a heading pull of at most 0.3 deg/s)."""


@dataclass
class _Entry:
    """A trusted fix and the dead-reckoning accumulators at that moment."""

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


ODOMETER_MEMORY_M = 10_000.0
"""The odometer scale is learnt with this memory (the weight of older driving falls by e
per this many metres): a tyre's scale changes over tens of kilometres, if at all."""
ODOMETER_MIN_LEARNT_M = 1000.0
"""The along-track check starts once the scale has been learnt over this distance."""


class _LearntWhenOld:
    """What trusted fixes teach, learnt only once they are ``delay_s`` old (a drift must
    not teach it before the horizons could see it); dropped while still pending when an
    alarm is raised."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self._queue: deque[tuple[float, tuple[float, ...]]] = deque()

    def _pend(self, t_s: float, *values: float) -> None:
        self._queue.append((t_s, values))

    def _learn(self, *values: float) -> None:
        raise NotImplementedError

    def advance(self, t_s: float) -> None:
        queue = self._queue
        while queue and queue[0][0] <= t_s - self.delay_s:
            self._learn(*queue.popleft()[1])

    def forget_pending(self) -> None:
        """Values not yet learnt are suspect (an alarm was raised): drop them."""
        self._queue.clear()


class OdometerScale(_LearntWhenOld):
    """The odometer's scale against the GPS along-track distance, learnt from trusted
    fixes once they are ``delay_s`` old, with a memory of ``ODOMETER_MEMORY_M``."""

    def __init__(self, delay_s: float) -> None:
        super().__init__(delay_s)
        self._along = 0.0
        self._odometer = 0.0

    @property
    def learnt_m(self) -> float:
        """The (forgetting) odometer distance learnt over."""
        return self._odometer

    @property
    def scale(self) -> float:
        return self._along / self._odometer if self._odometer > 0.0 else 1.0

    def add(self, t_s: float, along_m: float, odometer_m: float) -> None:
        """A trusted fix's increments; learnt once ``delay_s`` has passed."""
        self._pend(t_s, along_m, odometer_m)

    def _learn(self, *values: float) -> None:
        along, odometer = values
        keep = math.exp(-odometer / ODOMETER_MEMORY_M)
        self._along = self._along * keep + along
        self._odometer = self._odometer * keep + odometer


class AlongLevel(_LearntWhenOld):
    """One horizon's along-track error level on this drive against the calibration drives':
    √(mean z² / the calibration's), each z² at most 1 (a multipath jump is not the
    receiver's level), the calibration's mean counted as ``prior_n`` comparisons. The
    calibration has to cover its worst receiver; a drive's own may be several times
    quieter (over each of 45 consumer drives, 5 calibration and 40 fresh ones, the 60 s
    horizon's level was 0.32–1.45). As the odometer scale, it learns only from trusted
    fixes once they are ``delay_s`` old, and drops those pending when an alarm is raised:
    a drift must not teach it first."""

    def __init__(self, mean_z2: float, delay_s: float, prior_n: float, memory_n: float,
                 floor: float) -> None:
        super().__init__(delay_s)
        self.mean_z2 = mean_z2
        self.floor = floor
        self._keep = 1.0 - 1.0 / memory_n
        self._sum = prior_n * mean_z2
        self._n = prior_n

    @property
    def level(self) -> float:
        if self.mean_z2 <= 0.0:
            return 1.0
        return max(self.floor, math.sqrt(self._sum / self._n / self.mean_z2))

    def add(self, t_s: float, z: float) -> None:
        self._pend(t_s, min(z * z, 1.0))

    def _learn(self, *values: float) -> None:
        (z2,) = values
        self._sum = self._sum * self._keep + z2
        self._n = self._n * self._keep + 1.0


@dataclass
class _Track:
    """Dead-reckoning from the last trusted fix with the monitor's own predictions."""

    gps_east_m: float
    gps_north_m: float
    east_m: float = 0.0
    north_m: float = 0.0
    distance_m: float = 0.0
    peak_residual_m: float = 0.0
    base_sigma_m: float = 0.0
    """σ of where the track started (0 at a fix; the slow reference's, after a drift)."""


class ConsistencyCheck:
    """The slow reference's dead-reckoning, trusted fixes per horizon, z and CUSUM tests."""

    def __init__(self, calibration: ConsistencyCalibration,
                 config: ConsistencyConfig | None = None,
                 reference: ReferenceConfig = SLOW_REFERENCE) -> None:
        self.calibration = calibration
        self.config = config or ConsistencyConfig()
        self.reference = OdometryReference(reference)
        self.track: _Track | None = None
        self._entries: list[_Entry] = []
        self._times: list[float] = []
        self._cusum = [0.0] * len(calibration.horizons)
        self._longest_s = max((h.horizon_s for h in calibration.horizons), default=0.0)
        self._by_length = sorted(calibration.horizons, key=lambda h: h.horizon_s)
        self._dr = [0.0, 0.0]
        self._distance_m = 0.0
        self._distance_time = 0.0
        self._clock_s = 0.0
        self._pending = [0.0, 0.0]
        self._pending_s = 0.0
        self._last_fix: tuple[float, float] | None = None
        self._last_fix_s = -math.inf
        """Time of the last fix ``on_fix`` saw (a gap ends when the next is far later)."""
        self._gap_fix_s = -math.inf
        """Time of the last fix before the latest GPS gap."""
        self._settled_s = -math.inf
        """Fixes before this time count as from before the latest gap (``gap_settle_s``)."""
        self._last_fix_distance_m = 0.0
        self._warm_s = 0.0
        self.odometer = OdometerScale(self._longest_s)
        cfg = self.config
        self.levels = [AlongLevel(h.odometer_mean_z2, self._longest_s, cfg.level_prior_n,
                                  cfg.level_memory_n, cfg.level_floor)
                       for h in calibration.horizons]
        self._judged_along_z = [0.0] * len(calibration.horizons)
        """Per horizon: the judged fix's along-track z over the calibrated σ (0: none)."""
        self._along_m = 0.0
        self._odometer_m = 0.0
        self._pending_odometer_m = 0.0
        self._pending_predicted = [0.0, 0.0]
        self._judged: tuple[float, float, float] | None = None
        """(t, east, north) of the last fix judged: the along-track distance's last point."""
        self._along_step: float | None = None
        """The judged fix's along-track step from the one before (None: none, a gap)."""
        self._learn_mark: tuple[float, float] | None = None
        """(along-track, odometer m) summed at the last trusted fix the scale learns from."""
        self._along_direction: tuple[float, float] | None = None
        """The direction of the last step the odometer moved over (unit east, north)."""
        self._over_since = [math.inf] * len(calibration.horizons)
        """Per horizon: since when its along-track z has been over its threshold."""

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
        self._odometer_m += odometer_m
        self._pending_odometer_m += odometer_m
        self._pending_predicted[0] += predicted_en[0]
        self._pending_predicted[1] += predicted_en[1]
        if not ref.heading_known and main.heading_known:
            ref.heading_known = True
            self._warm_s = 0.0
        if ref.heading_known and self._warm_s < self.config.warmup_s:
            ref.follow(main)
            self._warm_s += duration_s
            if self._warm_s >= self.config.warmup_s:
                self._entries.clear()  # remembered while following the monitor's
                self._times.clear()
        if ref.heading_known:
            de, dn = ref.predict_en(window_heading_rad, body_disp_m)
            self._dr[0] += de
            self._dr[1] += dn
            self._pending[0] += de
            self._pending[1] += dn
            d = math.hypot(de, dn)
            self._distance_m += d
            self._distance_time += d * (self._clock_s + 0.5 * duration_s)
        ref.advance(heading_change_rad, duration_s, stationary)
        self._clock_s += duration_s
        self._pending_s += duration_s
        if self.track is not None:
            t = self.track
            t.east_m += predicted_en[0]
            t.north_m += predicted_en[1]
            t.distance_m += math.hypot(*predicted_en)

    def judge(self, t_s: float, east_m: float, north_m: float,
              max_gap_s: float = math.inf) -> ConsistencyResult:
        """Compare a fix with the trusted fix one horizon back; updates the CUSUMs. A fix
        more than ``max_gap_s`` after the previous one ends a GPS gap."""
        model = self.calibration.model
        results: list[HorizonResult] = []
        score, worst, test = 0.0, 0.0, ""
        if t_s - self._last_fix_s > max_gap_s:
            self._gap_fix_s = self._last_fix_s
            if (self._distance_m > self._last_fix_distance_m  # driven through
                    and self._last_fix_s > -math.inf):
                self._settled_s = t_s + self.config.gap_settle_s
        along_now = self._along_track(t_s, east_m, north_m, max_gap_s)
        self._judged_along_z = [0.0] * len(self.levels)
        if self.warming_up:
            return ConsistencyResult((), 0.0, 0.0)
        odometer = self.calibration.odometer
        learnt_m = self.odometer.learnt_m
        odometer_scale = self.odometer.scale
        for i, lim in enumerate(self.calibration.horizons):
            k = bisect.bisect_right(self._times, t_s - lim.horizon_s + 1e-6) - 1
            if k < 0:
                continue
            a = self._entries[k]
            gps = (east_m - a.gps_east_m, north_m - a.gps_north_m)
            dr = (self._dr[0] - a.dr_east_m, self._dr[1] - a.dr_north_m)
            r = math.hypot(gps[0] - dr[0], gps[1] - dr[1])
            age = t_s - a.t_s
            z_threshold, along_threshold = lim.z_threshold, lim.odometer_threshold
            for h in self._by_length:  # the longest horizon not older than that fix
                if h.horizon_s <= age + 1e-6:
                    z_threshold, along_threshold = h.z_threshold, h.odometer_threshold
            d = self._distance_m - a.distance_m
            lever = (self._distance_time - a.distance_time_m_s) - a.clock_s * d
            sigma = model.sigma_m(d, lever, age)
            across = a.t_s <= self._gap_fix_s
            gapped = across or a.t_s < self._settled_s
            if gapped:
                sigma *= model.gap_sigma_factor
            z = r / sigma
            self._cusum[i] = max(0.0, self._cusum[i] + z - lim.cusum_slack)
            along_r, along_z, persistent, odometer_m = math.nan, 0.0, False, 0.0
            level = self.levels[i].level
            if odometer is not None and not across and learnt_m >= ODOMETER_MIN_LEARNT_M:
                odometer_m = self._odometer_m - a.odometer_m
                along_r = (along_now - a.along_m) - odometer_scale * odometer_m
                calibrated = abs(along_r) / odometer.sigma_m(odometer_m, learnt_m, age)
                self._judged_along_z[i] = calibrated
                along_z = calibrated / level
            if odometer is not None and along_z > along_threshold:
                self._over_since[i] = min(self._over_since[i], t_s)
                persistent = t_s - self._over_since[i] >= odometer.persist_s - 1e-6
            else:
                self._over_since[i] = math.inf
            results.append(HorizonResult(lim.horizon_s, age, r, sigma, d, lever, z,
                                         self._cusum[i], z_threshold, gps, dr, gapped, along_r,
                                         odometer_m, learnt_m, along_z, level,
                                         along_threshold, persistent))
            s = z / z_threshold
            if s > score:
                score, worst, test = s, lim.horizon_s, "z"
            s = self._cusum[i] / lim.cusum_threshold
            if s > score:
                score, worst, test = s, lim.horizon_s, "cusum"
            if along_z > 0.0:
                s = along_z / along_threshold
                if not persistent:
                    s = min(s, 1.0)
                if s > score:
                    score, worst, test = s, lim.horizon_s, "along-track"
        return ConsistencyResult(tuple(results), score, worst, test)

    def _along_track(self, t_s: float, east_m: float, north_m: float,
                     max_gap_s: float) -> float:
        """The along-track distance summed up to this fix: its GPS step from the last one
        judged, projected on the predicted direction, a standing car's on the last direction
        driven (nothing across a gap)."""
        last, step = self._judged, None
        pe, pn = self._pending_predicted
        length = math.hypot(pe, pn)
        if self._pending_odometer_m > 0.0 and length > 0.0:
            self._along_direction = (pe / length, pn / length)
        if last is not None and t_s - last[0] <= max_gap_s:
            # standing, the prediction's direction is noise and a fix's noise would not
            # cancel in the sum: the last direction driven keeps the sum telescoping
            u = self._along_direction
            step = (east_m - last[1]) * u[0] + (north_m - last[2]) * u[1] if (
                u is not None) else 0.0
        self._judged = (t_s, east_m, north_m)
        self._along_step = step
        return self._along_m + (step or 0.0)

    def on_fix(self, t_s: float, east_m: float, north_m: float, clean: bool, trusted: bool,
               max_gap_s: float) -> None:
        """After a fix was judged. A ``clean`` one (no alarm) is remembered for every
        horizon and restarts the track; a ``trusted`` one (clean with a low score) also
        teaches the slow reference and, once old enough, the odometer scale."""
        ref = self.reference
        step = self._along_step
        self._along_m += step or 0.0
        if step is None or self.warming_up:  # nothing summed across a gap
            self._learn_mark = None
        elif trusted:
            # from the last trusted fix, the fixes between included: a fix's noise cancels
            # in the sum as it would not if the steps of untrusted fixes were left out
            mark = self._learn_mark
            if mark is not None and self._odometer_m > mark[1]:  # a standstill teaches nothing
                self.odometer.add(t_s, self._along_m - mark[0], self._odometer_m - mark[1])
            self._learn_mark = (self._along_m, self._odometer_m)
            for level, z in zip(self.levels, self._judged_along_z, strict=True):
                if z > 0.0:
                    level.add(t_s, z)
        self.odometer.advance(t_s)
        for level in self.levels:
            level.advance(t_s)
        if clean and ref.heading_known:
            if trusted and self._last_fix is not None and 0.0 < self._pending_s <= max_gap_s:
                gps = (east_m - self._last_fix[0], north_m - self._last_fix[1])
                ref.learn(gps, (self._pending[0], self._pending[1]), self._pending_s)
            self._append(_Entry(t_s, east_m, north_m, self._dr[0], self._dr[1],
                                self._distance_m, self._distance_time, self._clock_s,
                                self._along_m, self._odometer_m))
            self.track = _Track(east_m, north_m)
        self._last_fix = (east_m, north_m)
        self._last_fix_s = t_s
        self._last_fix_distance_m = self._distance_m
        self._pending = [0.0, 0.0]
        self._pending_s = 0.0
        self._pending_odometer_m = 0.0
        self._pending_predicted = [0.0, 0.0]
        self._along_step = None

    def _append(self, entry: _Entry) -> None:
        self._entries.append(entry)
        self._times.append(entry.t_s)
        # keep the newest entry at least the longest horizon old, and everything after it
        k = bisect.bisect_right(self._times, entry.t_s - self._longest_s) - 1
        if k > 64:
            del self._entries[:k]
            del self._times[:k]

    def latch(self, t_s: float, result: ConsistencyResult | None) -> None:
        """An alarm latched. Raised by the per-epoch checks (``result`` None) the track
        goes on from the last clean fix. Raised by this check, the track restarts where
        the slow reference puts the car, dead-reckoned from the fix the firing horizon
        compared with — a drift has already moved the last clean fix — and that
        comparison's own σ joins the tolerance."""
        self._forget_pending()
        self._learn_mark = None
        if result is None or not result.alarm:
            return
        fired = next(h for h in result.horizons if h.horizon_s == result.horizon_s)
        k = bisect.bisect_right(self._times, t_s - fired.age_s + 1e-6) - 1
        a = self._entries[max(k, 0)]
        self.track = _Track(a.gps_east_m + self._dr[0] - a.dr_east_m,
                            a.gps_north_m + self._dr[1] - a.dr_north_m,
                            base_sigma_m=fired.sigma_m)

    def _forget_pending(self) -> None:
        """What trusted fixes taught but is not yet learnt may be the attack: drop it."""
        self.odometer.forget_pending()
        for level in self.levels:
            level.forget_pending()

    def track_agrees(self, east_m: float, north_m: float) -> tuple[bool, float, float]:
        """(agrees, residual m, tolerance m) of a fix against the latched track."""
        if self.track is None:
            return False, math.nan, math.nan
        t = self.track
        cfg = self.config
        r = math.hypot(east_m - t.gps_east_m - t.east_m, north_m - t.gps_north_m - t.north_m)
        t.peak_residual_m = max(t.peak_residual_m, r)
        model = self.calibration.model
        expected = cfg.clear_sigmas * model.track_sigma_m(t.distance_m)
        floor = cfg.clear_sigmas * max(model.track_sigma_m(0.0), t.base_sigma_m)
        tol = max(floor, min(expected, cfg.clear_fraction * t.peak_residual_m))
        return r <= tol, r, tol

    def reanchor(self, main: OdometryReference) -> None:
        """The latch cleared: the remembered fixes span the attack; start afresh from the
        next, with the monitor's reference (it kept learning from clean displacements
        while this one, suspicious, did not)."""
        self._entries.clear()
        self._times.clear()
        self._cusum = [0.0] * len(self._cusum)
        self._over_since = [math.inf] * len(self._over_since)
        ref = self.reference
        ref.heading_known = main.heading_known
        ref.follow(main)

    def reset(self) -> None:
        """Nothing since the last fix can be dead-reckoned (the CAN signals went stale)."""
        self._entries.clear()
        self._times.clear()
        self._cusum = [0.0] * len(self._cusum)
        self.track = None
        self.reference.forget_heading()
        self._last_fix = None
        self._pending = [0.0, 0.0]
        self._pending_s = 0.0
        self._over_since = [math.inf] * len(self._over_since)
        self._judged = None
        self._along_step = None
        self._along_direction = None
        self._learn_mark = None
        self._pending_odometer_m = 0.0
        self._pending_predicted = [0.0, 0.0]
        self._forget_pending()
