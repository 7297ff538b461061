"""The along-track check: the GPS distance along the track against the wheel odometer.

Each comparison of a horizon also checks the along-track distance against the odometer
(``OdometerModel``; on when the calibration has it): the GPS step of every fix since the
one compared with, projected on the monitor's predicted direction (a heading 3° off
shortens it by 0.14 %; a standing car's on the last direction driven, so that each fix's
noise cancels in the sum), summed, against the speedometer's distance times a scale learnt
(``OdometerScale``) from trusted fixes once they are older than the longest horizon (from
the distance between one trusted fix and the next, every fix between counted, never at a
standstill). A tyre's scale does not change in minutes, so it need not follow the GPS the
way the references' heading and scale must (a gyro bias wanders): a drift's along-track
part shows in full where the slow reference absorbs most of it. Its expected error, in
that one axis, is

    σ_a² = σ_0² + 2·σ_w²·(1 − exp(−a/τ)) + (σ_s · D)² + q · D² / D_learnt

(D the odometer distance of the comparison, D_learnt the distance the scale was learnt
over, a the age of the fix compared with, τ the receiver's wandering error's), for a
receiver with a wandering error times the drive's own level (``AlongLevel``: the
calibration covers its worst receiver, a drive's is often quieter). A comparison counts
only once it has been over its threshold for ``persist_s`` (``Persistence``: the
calibration's longest multipath step; a jump lasts seconds, a drift goes on).
Comparisons across a GPS gap, and those before the scale has been learnt over
``ODOMETER_MIN_LEARNT_M``, are not made.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from gpsguard.core.consistency.models import (
    TIME_SLACK_S,
    ConsistencyCalibration,
    ConsistencyConfig,
    OdometerModel,
)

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
    quieter. As the odometer scale, it learns only from trusted fixes once they are
    ``delay_s`` old, and drops those pending when an alarm is raised: a drift must not
    teach it first."""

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


class Persistence:
    """The least of a test's values over its last ``persist_s``: the test has been over a
    threshold that long exactly when this least value is. The stretch is every value
    since the newest one at least ``persist_s`` old (None until there is one); ``clear``
    starts it again. The check and its calibration both hold values to it."""

    def __init__(self, persist_s: float) -> None:
        self.persist_s = persist_s
        self._times: deque[tuple[int, float]] = deque()
        """(sequence number, time) of every value in the stretch."""
        self._rising: deque[tuple[int, float]] = deque()
        """(sequence number, value) of the stretch's rising minima."""
        self._n = 0

    def update(self, t_s: float, value: float) -> float | None:
        """Add a value at ``t_s``; the least over the stretch that ends with it."""
        times, rising = self._times, self._rising
        while rising and rising[-1][1] >= value:
            rising.pop()
        rising.append((self._n, value))
        times.append((self._n, t_s))
        self._n += 1
        # the oldest kept is the newest one at least persist_s old: drop those before it
        while len(times) > 1 and t_s - times[1][1] >= self.persist_s - TIME_SLACK_S:
            gone, _ = times.popleft()
            if rising[0][0] == gone:
                rising.popleft()
        if t_s - times[0][1] < self.persist_s - TIME_SLACK_S:
            return None
        return rising[0][1]

    def clear(self) -> None:
        self._times.clear()
        self._rising.clear()


@dataclass(frozen=True)
class AlongComparison:
    """One horizon's along-track comparison (``residual_m`` NaN, ``z`` 0: not made)."""

    residual_m: float = math.nan
    """GPS along-track distance less the odometer's, scaled (m)."""
    odometer_m: float = 0.0
    """The odometer's distance since the fix compared with (unscaled, m)."""
    z: float = 0.0
    """|residual| over its σ, the calibrated one × ``level``."""
    level: float = 1.0
    persistent: bool = False
    """``z`` has been over its threshold for the model's ``persist_s``."""


class AlongTrack:
    """The along-track sums, the odometer scale and every horizon's level and persistence."""

    def __init__(self, calibration: ConsistencyCalibration, config: ConsistencyConfig,
                 delay_s: float) -> None:
        self.model: OdometerModel | None = calibration.odometer
        self.odometer = OdometerScale(delay_s)
        self.levels = [AlongLevel(h.odometer_mean_z2, delay_s, config.level_prior_n,
                                  config.level_memory_n, config.level_floor)
                       for h in calibration.horizons]
        persist_s = self.model.persist_s if self.model is not None else 0.0
        self._persistence = [Persistence(persist_s) for _ in calibration.horizons]
        self._judged_z = [0.0] * len(calibration.horizons)
        """Per horizon: the judged fix's along-track z over the calibrated σ (0: none)."""
        self.along_m = 0.0
        """GPS along-track distance summed since the drive's start (m)."""
        self.odometer_m = 0.0
        """Odometer distance summed since the drive's start (unscaled, m)."""
        self._pending_odometer_m = 0.0
        self._pending_predicted = [0.0, 0.0]
        self._judged: tuple[float, float, float] | None = None
        """(t, east, north) of the last fix judged: the along-track distance's last point."""
        self._step: float | None = None
        """The judged fix's along-track step from the one before (None: none, a gap)."""
        self._learn_mark: tuple[float, float] | None = None
        """(along-track, odometer m) summed at the last trusted fix the scale learns from."""
        self._direction: tuple[float, float] | None = None
        """The direction of the last step the odometer moved over (unit east, north)."""

    def advance(self, odometer_m: float, predicted_en: tuple[float, float]) -> None:
        """One epoch: the speedometer's distance and the monitor's predicted displacement."""
        self.odometer_m += odometer_m
        self._pending_odometer_m += odometer_m
        self._pending_predicted[0] += predicted_en[0]
        self._pending_predicted[1] += predicted_en[1]

    def sum_to(self, t_s: float, east_m: float, north_m: float, max_gap_s: float) -> float:
        """The along-track distance summed up to this fix: its GPS step from the last one
        judged, projected on the predicted direction, a standing car's on the last direction
        driven (nothing across a gap). Starts the fix's judgement."""
        last, step = self._judged, None
        pe, pn = self._pending_predicted
        length = math.hypot(pe, pn)
        if self._pending_odometer_m > 0.0 and length > 0.0:
            self._direction = (pe / length, pn / length)
        if last is not None and t_s - last[0] <= max_gap_s:
            # standing, the prediction's direction is noise and a fix's noise would not
            # cancel in the sum: the last direction driven keeps the sum telescoping
            u = self._direction
            step = (east_m - last[1]) * u[0] + (north_m - last[2]) * u[1] if (
                u is not None) else 0.0
        self._judged = (t_s, east_m, north_m)
        self._step = step
        self._judged_z = [0.0] * len(self.levels)
        return self.along_m + (step or 0.0)

    def compare(self, i: int, t_s: float, along_now_m: float, since_along_m: float,
                since_odometer_m: float, age_s: float, across_gap: bool,
                threshold: float) -> AlongComparison:
        """Horizon ``i``'s comparison with the fix whose sums were ``since_*``."""
        model, level = self.model, self.levels[i].level
        if model is None:
            return AlongComparison(level=level)
        residual, z, odometer_m = math.nan, 0.0, 0.0
        learnt_m = self.odometer.learnt_m
        if not across_gap and learnt_m >= ODOMETER_MIN_LEARNT_M:
            odometer_m = self.odometer_m - since_odometer_m
            residual = (along_now_m - since_along_m) - self.odometer.scale * odometer_m
            calibrated = abs(residual) / model.sigma_m(odometer_m, learnt_m, age_s)
            self._judged_z[i] = calibrated
            z = calibrated / level
        least = self._persistence[i].update(t_s, z - threshold)
        return AlongComparison(residual, odometer_m, z, level,
                               persistent=least is not None and least > 0.0)

    def on_fix(self, t_s: float, trusted: bool, warming_up: bool) -> None:
        """After a fix was judged; a ``trusted`` one teaches the scale and the levels."""
        step = self._step
        self.along_m += step or 0.0
        if step is None or warming_up:  # nothing summed across a gap
            self._learn_mark = None
        elif trusted:
            # from the last trusted fix, the fixes between included: a fix's noise cancels
            # in the sum as it would not if the steps of untrusted fixes were left out
            mark = self._learn_mark
            if mark is not None and self.odometer_m > mark[1]:  # a standstill teaches nothing
                self.odometer.add(t_s, self.along_m - mark[0], self.odometer_m - mark[1])
            self._learn_mark = (self.along_m, self.odometer_m)
            for level, z in zip(self.levels, self._judged_z, strict=True):
                if z > 0.0:
                    level.add(t_s, z)
        self.odometer.advance(t_s)
        for level in self.levels:
            level.advance(t_s)
        self._pending_odometer_m = 0.0
        self._pending_predicted = [0.0, 0.0]
        self._step = None

    def latch(self) -> None:
        """An alarm was raised: what trusted fixes taught but is not yet learnt may be the
        attack, and the next trusted fix starts the scale's sums afresh."""
        self.forget_pending()
        self._learn_mark = None

    def forget_pending(self) -> None:
        self.odometer.forget_pending()
        for level in self.levels:
            level.forget_pending()

    def restart_persistence(self) -> None:
        for p in self._persistence:
            p.clear()

    def reset(self) -> None:
        """Nothing since the last fix can be summed (the CAN signals went stale)."""
        self.restart_persistence()
        self._judged = None
        self._step = None
        self._direction = None
        self._learn_mark = None
        self._pending_odometer_m = 0.0
        self._pending_predicted = [0.0, 0.0]
        self.forget_pending()
