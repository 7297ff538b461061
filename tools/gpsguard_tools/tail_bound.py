"""A threshold for a target false-alarm rate from a few minutes of clean errors.

The largest error of a short drive is a low estimate of the largest error of the next hour.
So each static threshold comes from the tail of the clean errors instead (peaks over a
threshold): above the base ``u`` (the ``BASE_QUANTILE`` of the errors) the excesses are
taken as exponential with mean β, and the errors cross a level x in clusters at the rate

    λ(x) = θ · N_u / T · exp(−(x − u) / β)      per hour of driving,

N_u the errors above u in T hours, θ the extremal index (the reciprocal of the mean
cluster size: errors that stay above u for several epochs raise one alarm, and are one
piece of evidence, not several), from the times between exceedances (Ferro & Segers'
intervals estimator). A pure exponential tail is on the large side for errors whose tail
is lighter (Gaussian-like), which is what a threshold wants.

How few clusters were seen is taken into account: the threshold is set where the rate is
the target with the *upper* one-sided ``CONFIDENCE`` bounds of both the cluster rate
(Poisson in θ·N_u clusters) and the tail's mean excess (a χ² bound in the same count).
With few clusters both bounds are wide and the threshold is high; as the driving grows
they close on the fitted values and the threshold on the one the tail predicts.

A CUSUM's level is a threshold on a process whose samples are nothing like independent:
S rises over an excursion and returns to 0, and one excursion is one alarm at most. So its
tail is fitted to the peaks of the excursions (``cusum_peaks``, ``fit_peaks``), each one
independent exceedance (θ = 1), the same exponential tail above the peaks'
``PEAK_BASE_QUANTILE`` (a CUSUM of a random walk with negative drift has an exponential
tail of excursion heights) and the same bounds in their count.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
from numpy.typing import NDArray

BASE_QUANTILE = 0.9
PEAK_BASE_QUANTILE = 0.5
"""The CUSUM's tail starts at the median excursion peak: a few minutes hold only a few
excursions, and each is already one cluster."""
MIN_BLOCK_SAMPLES = 10
"""``scale_bound`` leaves out blocks with fewer samples."""
CONFIDENCE = 0.95
CONVERGED_FRACTION = 0.1
"""``minutes_needed``: the driving after which the threshold comes within this fraction of
the fitted tail's own threshold."""
MAX_DOUBLINGS = 40
"""``minutes_needed`` looks this many doublings of the driving seen ahead, then says ∞."""


def _chi2_cdf(x: float, dof: float) -> float:
    """P(χ²_dof ≤ x): the regularized lower incomplete gamma P(dof/2, x/2), by its series
    below the mean and its continued fraction above (Numerical Recipes' gammp)."""
    a, y = 0.5 * dof, 0.5 * x
    if y <= 0:
        return 0.0
    log_front = a * math.log(y) - y - math.lgamma(a)
    if y < a + 1.0:
        term = total = 1.0 / a
        n = a
        while abs(term) > 1e-14 * abs(total):
            n += 1.0
            term *= y / n
            total += term
        return min(1.0, total * math.exp(log_front))
    b, c, d = y + 1.0 - a, 1e300, 1.0 / (y + 1.0 - a)
    h = d
    for i in range(1, 1000):
        an = -i * (i - a)
        b += 2.0
        d = 1.0 / (an * d + b if abs(an * d + b) > 1e-300 else 1e-300)
        c = b + an / c if abs(b + an / c) > 1e-300 else 1e-300
        h *= d * c
        if abs(d * c - 1.0) < 1e-14:
            break
    return max(0.0, 1.0 - math.exp(log_front) * h)


def chi2_quantile(p: float, dof: float) -> float:
    """The p quantile of χ² with ``dof`` (> 0) degrees of freedom, by bisection."""
    low, high = 0.0, dof + 20.0 * math.sqrt(2.0 * dof) + 50.0
    for _ in range(100):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if _chi2_cdf(mid, dof) < p else (low, mid)
    return 0.5 * (low + high)


def extremal_index(gaps: NDArray[np.float64]) -> float:
    """θ from the times between consecutive exceedances in samples (Ferro & Segers 2003)."""
    if gaps.size == 0:
        return 1.0
    if gaps.max() <= 2:
        theta = 2.0 * gaps.sum() ** 2 / (gaps.size * float(np.sum(gaps ** 2)))
    else:
        g = gaps - 1.0
        denominator = gaps.size * float(np.sum(g * (gaps - 2.0)))
        theta = 2.0 * g.sum() ** 2 / denominator if denominator > 0 else 1.0
    return float(min(1.0, theta))


@dataclass(frozen=True)
class TailFit:
    """The tail of one kind of clean error, and the thresholds it supports (same units as
    the errors; rates per hour of driving)."""

    base: float
    """u: the errors' ``BASE_QUANTILE``."""
    exceedances: int
    """N_u."""
    theta: float
    mean_excess: float
    """β̂."""
    hours: float
    largest: float

    @property
    def clusters(self) -> float:
        """θ·N_u: the independent exceedances, the count the confidence bounds are in."""
        return max(1.0, self.theta * self.exceedances)

    def _rates(self, hours: float) -> tuple[float, float, float, float]:
        k = self.clusters * hours / self.hours
        rate = k / hours
        rate_up = chi2_quantile(CONFIDENCE, 2.0 * k + 2.0) / (2.0 * hours)
        beta_up = 2.0 * k * self.mean_excess / chi2_quantile(1.0 - CONFIDENCE, 2.0 * k)
        return rate, self.mean_excess, rate_up, beta_up

    def rate_per_hour(self, threshold: float) -> float:
        """The fitted rate of clusters above ``threshold`` (the false alarms it predicts)."""
        rate, beta, _, _ = self._rates(self.hours)
        return rate * math.exp(-max(0.0, threshold - self.base) / beta) if beta > 0 else 0.0

    def fitted_threshold(self, target_per_hour: float) -> float:
        """Where the fitted tail crosses the target: the threshold of unlimited driving."""
        rate, beta, _, _ = self._rates(self.hours)
        return self.base + beta * math.log(max(1.0, rate / target_per_hour))

    def bound_threshold(self, target_per_hour: float, hours: float | None = None) -> float:
        """Where the upper bounds cross the target, from ``hours`` of driving with this
        tail (default: the driving seen)."""
        _, _, rate_up, beta_up = self._rates(hours or self.hours)
        return self.base + beta_up * math.log(max(1.0, rate_up / target_per_hour))

    def threshold(self, target_per_hour: float) -> float:
        """The calibrated threshold: the bound for the driving seen. (Not floored at the
        largest error seen: over more than 1 / target hours of calibration the target
        itself expects errors above the threshold.)"""
        return self.bound_threshold(target_per_hour)

    def minutes_needed(self, target_per_hour: float) -> float:
        """Minutes of driving after which the bound comes within ``CONVERGED_FRACTION`` of
        the fitted threshold (the same tail assumed)."""
        goal = (1.0 + CONVERGED_FRACTION) * self.fitted_threshold(target_per_hour)
        low, high = self.hours, self.hours
        if self.bound_threshold(target_per_hour, high) <= goal:
            return 60.0 * self.hours
        for _ in range(MAX_DOUBLINGS):
            if self.bound_threshold(target_per_hour, high) <= goal:
                break
            low, high = high, 2.0 * high
        else:
            return math.inf
        for _ in range(40):
            mid = math.sqrt(low * high)
            low, high = (low, mid) if self.bound_threshold(target_per_hour, mid) <= goal \
                else (mid, high)
        return 60.0 * high

    def prediction(self, threshold: float, share_per_hour: float) -> dict[str, float]:
        """What this fit predicts of ``threshold`` set for ``share_per_hour`` (the
        calibration file's ``metadata.false_alarms`` entry)."""
        return {"threshold": threshold, "predicted_per_hour": self.rate_per_hour(threshold),
                "share_per_hour": share_per_hour, "minutes_driven": 60.0 * self.hours,
                "minutes_needed": self.minutes_needed(share_per_hour),
                "largest_seen": self.largest, "clusters": self.clusters,
                "tail_base": self.base, "tail_mean_excess": self.mean_excess,
                "extremal_index": self.theta}


def fit_tail(sessions: Sequence[NDArray[np.float64]], hours: float) -> TailFit | None:
    """The tail of the positive errors of ``sessions`` (each in time order, one per epoch
    judged) over ``hours`` of driving; None when fewer than two are positive."""
    positive = [np.asarray(s, dtype=float)[np.asarray(s) > 0] for s in sessions]
    values = np.concatenate(positive) if positive else np.zeros(0)
    if values.size < 2 or hours <= 0:
        return None
    base = float(np.quantile(values, BASE_QUANTILE))
    gaps: list[NDArray[np.float64]] = []
    for s in positive:
        at = np.flatnonzero(s > base).astype(float)
        gaps.append(np.diff(at))
    excess = values[values > base] - base
    if excess.size == 0:
        return None
    return TailFit(base, int(excess.size), extremal_index(np.concatenate(gaps)),
                   float(excess.mean()), hours, float(values.max()))


def cusum_peaks(z: NDArray[np.float64], slack: float) -> NDArray[np.float64]:
    """The peak of each excursion of S ← max(0, S + z − slack) from 0 (``z`` in time order;
    an excursion still open at the end counts with its peak so far)."""
    peaks: list[float] = []
    s, peak = 0.0, 0.0
    for x in z:
        s = max(0.0, s + float(x) - slack)
        peak = max(peak, s)
        if s == 0.0 and peak > 0.0:
            peaks.append(peak)
            peak = 0.0
    if peak > 0.0:
        peaks.append(peak)
    return np.asarray(peaks, dtype=float)


def fit_peaks(sessions: Sequence[NDArray[np.float64]], hours: float) -> TailFit | None:
    """The tail of excursion peaks (``cusum_peaks`` of each session) over ``hours`` of
    driving, each peak one independent exceedance; None when fewer than two peaks."""
    peaks = np.concatenate([np.asarray(s, dtype=float) for s in sessions]) if sessions \
        else np.zeros(0)
    peaks = peaks[peaks > 0]
    if peaks.size < 2 or hours <= 0:
        return None
    base = float(np.quantile(peaks, PEAK_BASE_QUANTILE))
    excess = peaks[peaks > base] - base
    if excess.size == 0:
        return None
    return TailFit(base, int(excess.size), 1.0, float(excess.mean()), hours,
                   float(peaks.max()))


def scale_bound(blocks: Sequence[NDArray[np.float64]], quantile: float,
                one_stretch: bool = False) -> float:
    """How many times the pooled ``quantile`` of ``blocks`` that of the driving to come
    may be, at ``CONFIDENCE`` (at least 1): the upper confidence bound of the typical
    (median) log-quantile across blocks, from their spread (the MAD's normal σ, bounded
    by χ² in the blocks seen); with ``one_stretch``, the upper prediction bound of one
    new block's instead (what a figure that one stretch can cross, a CUSUM's slack,
    needs). Two stretches of driving differ in speed, roads and the receiver's wander,
    so a scale fitted on a few is off on the rest by a factor that only the spread
    between the stretches seen can tell: few stretches, a wide bound; many, close to 1
    (to the spread itself for one stretch). Fewer than two blocks: 1 (nothing to tell
    the spread from)."""
    usable = [np.asarray(b, dtype=float) for b in blocks if np.size(b) >= MIN_BLOCK_SAMPLES]
    values = [float(np.quantile(b, quantile)) for b in usable]
    if len(values) < 2 or min(values) <= 0.0:
        return 1.0
    logs = np.log(values)
    n = len(logs)
    # robust to a stretch unlike the others (a long stop, where z is all noise): the MAD
    spread = 1.4826 * float(np.median(np.abs(logs - np.median(logs))))
    spread_up = spread * math.sqrt((n - 1) / chi2_quantile(1.0 - CONFIDENCE, n - 1))
    width = math.sqrt(1.0 + 1.0 / n) if one_stretch else 1.0 / math.sqrt(n)
    upper = float(np.median(logs)) + NormalDist().inv_cdf(CONFIDENCE) * spread_up * width
    pooled = float(np.quantile(np.concatenate(usable), quantile))
    return max(1.0, math.exp(upper) / pooled)
