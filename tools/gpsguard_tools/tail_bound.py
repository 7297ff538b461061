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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

BASE_QUANTILE = 0.9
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
