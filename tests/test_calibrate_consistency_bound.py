"""The consistency check's thresholds for a target rate, bounded in n (consistency_limits)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from gpsguard.core.consistency import ErrorModel
from gpsguard_tools.calibrate_consistency import (
    CUSUM_SLACK,
    MIN_CUSUM_LEVEL,
    ConsistencySamples,
)
from gpsguard_tools.consistency_limits import horizon_limits, prediction_key

UNIT = ErrorModel(gps_noise_m=1 / math.sqrt(2.0), distance_sigma=0.0, bias_sigma_rps=0.0,
                  track_distance_sigma=0.0)
"""σ = 1 m for every comparison: a residual in metres is its z."""


def correlated_z(minutes: float, seed: int, tau_epochs: float) -> np.ndarray:
    """|z| at 10 Hz, a first-order Gauss-Markov process of unit σ (a horizon's z)."""
    n = round(minutes * 600)
    rho = math.exp(-1.0 / tau_epochs)
    w = np.random.default_rng(seed).normal(0.0, math.sqrt(1 - rho * rho), n)
    x = np.empty(n)
    x[0] = w[0] / math.sqrt(1 - rho * rho)
    for i in range(1, n):
        x[i] = rho * x[i - 1] + w[i]
    return np.abs(x)


def drive(minutes: float, seed: int) -> ConsistencySamples:
    """A drive's comparisons: the 10 s horizon's z correlated over 1 s, the 60 s one's over
    30 s (its comparisons share most of their displacement), one of each per fix."""
    z10, z60 = correlated_z(minutes, seed, 10.0), correlated_z(minutes, seed + 1000, 300.0)
    n = z10.size
    t = np.arange(n, dtype=np.float64) * 0.1
    zeros = np.zeros(2 * n)
    return ConsistencySamples(f"s{seed}", np.tile([10.0, 60.0], n),
                              np.column_stack([z10, z60]).ravel(), zeros, zeros, t,
                              np.zeros((n, 2)), np.zeros((n, 2)),
                              sample_t_s=np.repeat(t, 2))


def limits_of(minutes: float, seed: int, model: ErrorModel = UNIT,
              slack_percentile: float | None = 99.0) -> dict[float, tuple[float, float, float]]:
    """horizon → (z threshold, slack, CUSUM level) for 0.1 false alarms per hour."""
    limits, _ = horizon_limits([drive(minutes, seed)], model, 0.1, minutes / 60,
                               slack_percentile)
    return {h.horizon_s: (h.z_threshold, h.cusum_slack, h.cusum_threshold) for h in limits}


def test_a_few_minutes_give_higher_z_thresholds_than_hours_of_the_same_driving() -> None:
    """The old rule (margin × the largest z seen) did the opposite: the largest z grows with
    the driving, so a short calibration got the lower threshold. (A 95 % bound: the median
    over drives, not every drive.)"""
    long = limits_of(240, 0)
    short = [limits_of(4, seed) for seed in range(8)]
    for horizon in (10.0, 60.0):
        assert np.median([s[horizon][0] for s in short]) > long[horizon][0]
    assert all(s[10.0][0] > long[10.0][0] for s in short)


def test_the_correlated_horizon_is_bounded_wider_than_the_independent_one() -> None:
    """Over 4 min the 60 s horizon's z (correlated over 30 s) holds a handful of independent
    exceedances, the 10 s one's (1 s) hundreds: its bound sits further above its fit."""
    _, predictions = horizon_limits([drive(4, 5)], UNIT, 0.1, 4 / 60, 99.0)
    z10 = predictions[prediction_key(10.0, "z_threshold")]
    z60 = predictions[prediction_key(60.0, "z_threshold")]
    assert z60["clusters"] < 0.25 * z10["clusters"]
    assert z60["minutes_needed"] > 2 * z10["minutes_needed"]
    for p in (z10, z60):
        assert p["share_per_hour"] == 0.1
        assert 0 < p["predicted_per_hour"] < 0.1
        assert p["minutes_driven"] == pytest.approx(4.0)


def test_the_z_thresholds_converge_as_the_driving_grows() -> None:
    """The 10 s horizon's threshold closes on that of hours of the same driving; the 60 s
    one, a few independent exceedances in 4 min, says it needs far longer."""
    spread = {minutes: [limits_of(minutes, seed)[10.0][0] for seed in range(3)]
              for minutes in (4, 40, 240)}
    truth = float(np.median(spread[240]))
    assert max(spread[240]) - min(spread[240]) < 0.05 * truth
    assert (max(abs(x - truth) for x in spread[40])
            < max(abs(x - truth) for x in spread[4]))
    assert all(x > truth for x in spread[4])


def test_an_error_model_off_by_a_factor_gives_the_same_decisions() -> None:
    """σ is scaled from the same drives the thresholds come from; a σ twice as large
    halves every z, and the thresholds and slack halve with them (the CUSUM's floor aside):
    the model's scale needs no bound of its own."""
    doubled = replace(UNIT, gps_noise_m=2 * UNIT.gps_noise_m)
    unit, half = limits_of(4, 7), limits_of(4, 7, doubled)
    for horizon in (10.0, 60.0):
        assert half[horizon][0] == pytest.approx(unit[horizon][0] / 2, rel=1e-9)
        assert half[horizon][1] == pytest.approx(unit[horizon][1] / 2, rel=1e-9)


def test_the_receivers_cusum_slack_holds_on_driving_not_yet_seen() -> None:
    """The slack is the clean z's 99th percentile times how far a new minute's may lie
    above it (``scale_bound``, from the spread between the minutes seen): four minutes
    give a wider factor than four hours. It never exceeds the fixed fraction of the z
    threshold, and the level is never below its floor."""
    for seed in range(3):
        short, long = limits_of(4, seed), limits_of(240, seed)
        z10 = correlated_z(240, seed, 10.0)
        assert long[10.0][1] > float(np.percentile(z10, 99))
        assert short[10.0][1] > long[10.0][1]
        for limits in (short, long):
            for z_threshold, slack, level in limits.values():
                assert slack <= CUSUM_SLACK * z_threshold + 1e-12
                assert level >= MIN_CUSUM_LEVEL
