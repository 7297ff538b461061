"""Best of N alternating runs: how ``gpsguard bench`` reports a figure on a noisy machine.

A shared machine's speed swings within seconds, so one run says little and two things run
one after the other are not compared fairly. Each contender runs ``rounds`` times, in turn
(A B A B …), so a slow spell hits them all; each one's figure is its best run, the run the
machine disturbed least.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class BestOf(Generic[T]):
    """Every contender's runs and figures in the order they ran, and its best run."""

    rounds: int
    order: list[str]
    """The contenders' names in the order they ran: A B A B …"""
    runs: dict[str, list[T]]
    figures: dict[str, list[float | None]]
    """Each run's figure; None where the run had none (NaN included, so JSON can hold it)."""
    best: dict[str, T]


def best_of_alternating(contenders: dict[str, Callable[[], T]], rounds: int,
                        figure: Callable[[T], float | None],
                        lower_is_better: bool = True) -> BestOf[T]:
    """Run each contender ``rounds`` times, alternating; the best by ``figure`` (lowest, or
    highest with ``lower_is_better=False``). A run whose figure is None or NaN is never best
    unless no run has one; then the first run is."""
    if rounds < 1:
        raise ValueError(f"rounds must be at least 1, not {rounds}")
    if not contenders:
        raise ValueError("nothing to run")
    order: list[str] = []
    runs: dict[str, list[T]] = {name: [] for name in contenders}
    figures: dict[str, list[float | None]] = {name: [] for name in contenders}
    for _ in range(rounds):
        for name, run in contenders.items():
            result = run()
            order.append(name)
            runs[name].append(result)
            value = figure(result)
            figures[name].append(None if value is None or math.isnan(value) else float(value))
    best = {name: runs[name][_best_index(figures[name], lower_is_better)] for name in contenders}
    return BestOf(rounds, order, runs, figures, best)


def best_figure(values: list[float | None], lower_is_better: bool = True) -> float | None:
    """The best of ``values`` (None only when every value is None)."""
    return values[_best_index(values, lower_is_better)]


def _best_index(values: list[float | None], lower_is_better: bool) -> int:
    sign = 1.0 if lower_is_better else -1.0
    keyed = [(v is None, 0.0 if v is None else sign * v, i) for i, v in enumerate(values)]
    return min(keyed)[2]
