"""The thresholds' bound in n: a tail fit with upper confidence bounds (tail_bound)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gpsguard_tools.tail_bound import (
    chi2_quantile,
    cusum_peaks,
    extremal_index,
    fit_peaks,
    fit_tail,
    scale_bound,
)

EPOCHS_PER_HOUR = 36_000  # verdicts at 10 Hz


def exponential_errors(minutes: float, seed: int, repeat: int = 1) -> np.ndarray:
    """Clean errors with P(error > x) = exp(-x), at 10 Hz; ``repeat`` > 1: each error held
    for that many epochs (errors in clusters of ``repeat``)."""
    n = round(minutes * 600 / repeat)
    return np.repeat(np.random.default_rng(seed).exponential(1.0, n), repeat)


@pytest.mark.parametrize(("p", "dof", "tabled"), [(0.95, 2, 5.991), (0.05, 2, 0.1026),
                                                  (0.95, 10, 18.307), (0.05, 10, 3.940),
                                                  (0.05, 400, 354.64)])
def test_chi2_quantiles_match_the_tables(p: float, dof: float, tabled: float) -> None:
    assert chi2_quantile(p, dof) == pytest.approx(tabled, rel=1e-3)


def test_a_few_minutes_give_a_higher_threshold_than_hours_of_the_same_errors() -> None:
    for seed in range(5):
        short = fit_tail([exponential_errors(4, seed, repeat=20)], 4 / 60)
        long = fit_tail([exponential_errors(400, seed, repeat=20)], 400 / 60)
        assert short is not None and long is not None
        # (the largest error seen grows with the driving: the old rule did the opposite)
        assert short.largest < long.largest
        assert short.threshold(1.0) > long.threshold(1.0)


def test_the_bound_closes_on_the_fitted_tail_as_the_driving_grows() -> None:
    fit = fit_tail([exponential_errors(4, 1, repeat=20)], 4 / 60)
    assert fit is not None
    gaps = [fit.bound_threshold(1.0, hours) - fit.fitted_threshold(1.0)
            for hours in (4 / 60, 1.0, 10.0, 1000.0)]
    assert all(a > b > 0 for a, b in zip(gaps, gaps[1:], strict=False))
    assert gaps[-1] < 0.02 * fit.fitted_threshold(1.0)
    needed = fit.minutes_needed(1.0)
    assert needed > 4
    assert fit.bound_threshold(1.0, needed / 60) <= 1.1 * fit.fitted_threshold(1.0) + 1e-9


def test_long_driving_sets_the_threshold_where_the_true_rate_is_the_target() -> None:
    fit = fit_tail([exponential_errors(4000, 2)], 4000 / 60)
    assert fit is not None
    truth = math.log(EPOCHS_PER_HOUR)  # 36 000 epochs/h × exp(-x) = 1 per hour
    assert fit.threshold(1.0) == pytest.approx(truth, rel=0.05)


@pytest.mark.parametrize("repeat", [1, 5])
def test_the_predicted_rate_is_close_to_the_true_one(repeat: int) -> None:
    """Errors held for ``repeat`` epochs cross a level once per hold: the extremal index
    counts the clusters, not the epochs, at the same fitted level."""
    errors = exponential_errors(400, 3, repeat)
    fit = fit_tail([errors], 400 / 60)
    assert fit is not None
    assert fit.theta == pytest.approx(1 / repeat, rel=0.15)
    for level in (6.0, 8.0):
        true_per_hour = EPOCHS_PER_HOUR / repeat * math.exp(-level)
        assert fit.rate_per_hour(level) == pytest.approx(true_per_hour, rel=0.3)


def test_at_the_threshold_the_predicted_rate_is_at_most_the_target() -> None:
    for minutes in (4, 40):
        fit = fit_tail([exponential_errors(minutes, 4, repeat=10)], minutes / 60)
        assert fit is not None
        assert fit.rate_per_hour(fit.threshold(0.5)) < 0.5
        assert fit.threshold(0.1) > fit.threshold(1.0)


def test_extremal_index_of_isolated_and_clustered_exceedances() -> None:
    assert extremal_index(np.array([50.0, 80.0, 30.0, 70.0])) == pytest.approx(1.0)
    # runs of 4 epochs, the runs at random (geometric) intervals
    between = np.random.default_rng(5).geometric(1 / 60, 200).astype(float)
    clustered = np.column_stack([np.ones((200, 3)), between]).ravel()
    assert extremal_index(clustered) == pytest.approx(0.25, rel=0.2)


def test_nothing_to_fit_without_two_positive_errors() -> None:
    assert fit_tail([np.zeros(100)], 0.1) is None
    assert fit_tail([np.array([0.0, 1.0, 0.0])], 0.1) is None


def moving_max_errors(minutes: float, seed: int, window: int) -> np.ndarray:
    """At 10 Hz, the largest of the last ``window`` draws of P(e > x) = exp(-x): a level x
    far in the tail is crossed at exp(-x) per epoch and then stays crossed for ``window``
    epochs (extremal index 1 / window), as a long horizon's z stays large while the
    comparisons share most of their displacement."""
    e = np.random.default_rng(seed).exponential(1.0, round(minutes * 600) + window - 1)
    return np.lib.stride_tricks.sliding_window_view(e, window).max(axis=1)


def upcrossings(x: np.ndarray, level: float) -> int:
    over = x > level
    return int(over[0]) + int(np.count_nonzero(over[1:] & ~over[:-1]))


def gauss_markov(minutes: float, seed: int, tau_epochs: float) -> np.ndarray:
    """|x| of a first-order Gauss-Markov process at 10 Hz with correlation time
    ``tau_epochs`` and unit σ: the shape of a 60 s horizon's z at 10 Hz."""
    n = round(minutes * 600)
    rho = math.exp(-1.0 / tau_epochs)
    w = np.random.default_rng(seed).normal(0.0, math.sqrt(1 - rho * rho), n)
    x = np.empty(n)
    x[0] = w[0] / math.sqrt(1 - rho * rho)
    for i in range(1, n):
        x[i] = rho * x[i - 1] + w[i]
    return np.abs(x)


def test_a_correlated_process_crosses_a_level_as_often_as_the_fit_predicts() -> None:
    """Errors that stay large over many epochs: the extremal index counts each run once,
    so the predicted rate is the rate of runs (upcrossings), not of epochs over the level."""
    window = 100
    fit = fit_tail([moving_max_errors(2000, 6, window)], 2000 / 60)
    assert fit is not None
    assert fit.theta == pytest.approx(1 / window, rel=0.35)
    held_out = moving_max_errors(2000, 7, window)
    for level in (7.0, 8.0):
        true_per_hour = upcrossings(held_out, level) / (2000 / 60)
        assert fit.rate_per_hour(level) == pytest.approx(true_per_hour, rel=0.4)
        # counting epochs over the level instead would predict ~100 times as many
        assert np.count_nonzero(held_out > level) > 30 * upcrossings(held_out, level)


def test_strong_correlation_leaves_few_independent_exceedances_and_a_higher_bound() -> None:
    """The same four minutes of |z|, once independent per epoch and once correlated over
    ~30 s (a 60 s horizon): the correlated one holds far fewer independent exceedances, so
    its bound sits further above its own fitted tail."""
    independent = fit_tail([np.abs(np.random.default_rng(8).normal(size=2400))], 4 / 60)
    correlated = fit_tail([gauss_markov(4, 8, 300.0)], 4 / 60)
    assert independent is not None and correlated is not None
    assert correlated.clusters < 0.1 * independent.clusters
    assert (correlated.threshold(0.1) / correlated.fitted_threshold(0.1)
            > 1.5 * independent.threshold(0.1) / independent.fitted_threshold(0.1))
    assert correlated.minutes_needed(0.1) > 10 * independent.minutes_needed(0.1)


def test_the_bound_on_a_correlated_process_covers_its_long_run_threshold() -> None:
    """Four minutes of a 30 s-correlated |z|: the 95 % bound is above the threshold of
    400 minutes of the same process in nearly every draw, and comes down with driving."""
    long = fit_tail([gauss_markov(400, 99, 300.0)], 400 / 60)
    assert long is not None
    truth = long.fitted_threshold(0.1)
    short = [fit_tail([gauss_markov(4, seed, 300.0)], 4 / 60) for seed in range(20)]
    covered = [f is not None and f.threshold(0.1) >= truth for f in short]
    assert sum(covered) >= 18
    medium = [fit_tail([gauss_markov(40, seed, 300.0)], 40 / 60) for seed in range(5)]
    assert (np.median([f.threshold(0.1) for f in medium if f is not None])
            < np.median([f.threshold(0.1) for f in short if f is not None]))


def test_cusum_peaks_are_one_per_excursion_from_zero() -> None:
    z = np.array([0.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.5, 0.0, 4.0])
    # slack 1: S = 0, 1, 3, 2, 1, 0, 0.5, 0, 3 (still open at the end)
    assert cusum_peaks(z, 1.0).tolist() == [3.0, 0.5, 3.0]
    assert cusum_peaks(np.zeros(10), 1.0).size == 0


@pytest.mark.parametrize("tau_epochs", [0.0, 10.0], ids=["independent-z", "z-correlated-1s"])
def test_the_cusum_level_from_a_few_minutes_covers_the_long_run_level(tau_epochs: float) -> None:
    """Peaks of a CUSUM (slack 1.5) over |z|: each excursion is one exceedance. Four
    minutes give a 95 % bound above the level hours of the same process fit, in nearly
    every draw; over hours the fit predicts how often a held-out drive's CUSUM crosses a
    level."""
    def z(minutes: float, seed: int) -> np.ndarray:
        if tau_epochs == 0.0:
            return np.abs(np.random.default_rng(seed).normal(size=round(minutes * 600)))
        return gauss_markov(minutes, seed, tau_epochs)

    long = fit_peaks([cusum_peaks(z(600, 100), 1.5)], 600 / 60)
    assert long is not None and long.theta == 1.0
    short = [fit_peaks([cusum_peaks(z(4, seed), 1.5)], 4 / 60) for seed in range(40)]
    levels = [f.threshold(0.1) for f in short if f is not None]
    assert len(levels) == 40
    assert sum(x > long.fitted_threshold(0.1) for x in levels) >= 35
    assert np.median(levels) > long.threshold(0.1)
    held_out = cusum_peaks(z(600, 101), 1.5)
    level = long.base + 3.0 * long.mean_excess
    true_per_hour = np.count_nonzero(held_out > level) / (600 / 60)
    assert long.rate_per_hour(level) == pytest.approx(true_per_hour, rel=0.5)


def test_no_cusum_tail_without_two_excursions() -> None:
    assert fit_peaks([np.array([3.0])], 0.1) is None
    assert fit_peaks([], 0.1) is None


def test_the_scale_of_driving_to_come_is_bounded_by_the_spread_between_stretches() -> None:
    """Minutes of errors whose scale differs from minute to minute (log-normal, σ 0.2):
    the 99th percentile of hours of such driving lies under the bound from 4 minutes in
    most draws (a 95 % bound; the spread from four stretches' MAD is a rough one, so
    somewhat fewer); the bound closes on 1 as the minutes grow; one minute tells nothing
    of the spread."""
    rng = np.random.default_rng(11)

    def minutes(n: int) -> list[np.ndarray]:
        return [rng.exponential(math.exp(rng.normal(0.0, 0.2)), 600) for _ in range(n)]

    hours = float(np.quantile(np.concatenate(minutes(2000)), 0.99))
    covered, factors = 0, []
    for _ in range(100):
        seen = minutes(4)
        factor = scale_bound(seen, 0.99)
        factors.append(factor)
        covered += hours <= factor * float(np.quantile(np.concatenate(seen), 0.99))
    assert covered >= 85
    assert np.median(factors) > scale_bound(minutes(400), 0.99)
    assert scale_bound(minutes(400), 0.99) < 1.1
    assert scale_bound(minutes(1), 0.99) == 1.0
