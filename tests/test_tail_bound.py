"""The static thresholds' bound in n: a tail fit with upper confidence bounds (tail_bound)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gpsguard_tools.tail_bound import chi2_quantile, extremal_index, fit_tail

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
