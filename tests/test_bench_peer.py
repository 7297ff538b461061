"""gpsguard bench on a noisy machine: best of N alternating runs, and the daemon's CPU beside
can.logger's on the same frames (what is run and reported; no figure is asserted)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

import pytest

from gpsguard_tools import bench_daemon
from gpsguard_tools.bench import BenchPlan, peer_figures
from gpsguard_tools.bench_rounds import best_figure, best_of_alternating
from gpsguard_tools.bench_steady import CAN_LOGGER, candump_spec, logger_filters
from gpsguard_tools.commands import bench


def _scripted(name: str, figures: list[float | None], calls: list[str]
              ) -> Callable[[], dict[str, Any]]:
    """A contender whose n-th run has figure ``figures[n]`` and logs its name in ``calls``."""
    runs = iter(range(len(figures)))

    def run() -> dict[str, Any]:
        n = next(runs)
        calls.append(name)
        return {"name": name, "n": n, "figure": figures[n]}

    return run


def test_contenders_run_in_turn_a_b_a_b_and_each_reports_its_best_run() -> None:
    calls: list[str] = []
    result = best_of_alternating({"A": _scripted("A", [3.0, 1.0, 2.0], calls),
                                  "B": _scripted("B", [5.0, 6.0, 4.0], calls)},
                                 3, lambda run: run["figure"])
    assert calls == ["A", "B", "A", "B", "A", "B"] == result.order
    assert result.rounds == 3
    assert result.best["A"]["n"] == 1 and result.best["B"]["n"] == 2
    assert result.figures == {"A": [3.0, 1.0, 2.0], "B": [5.0, 6.0, 4.0]}
    assert [run["n"] for run in result.runs["A"]] == [0, 1, 2]


def test_the_best_is_the_highest_when_higher_is_better() -> None:
    calls: list[str] = []
    result = best_of_alternating({"A": _scripted("A", [3.0, 1.0, 2.0], calls)}, 3,
                                 lambda run: run["figure"], lower_is_better=False)
    assert result.best["A"]["n"] == 0


def test_a_run_without_a_figure_is_never_best_unless_none_has_one() -> None:
    calls: list[str] = []
    result = best_of_alternating({"A": _scripted("A", [None, math.nan, 7.0], calls),
                                  "B": _scripted("B", [None, math.nan, None], calls)},
                                 3, lambda run: run["figure"])
    assert result.best["A"]["n"] == 2
    assert result.best["B"]["n"] == 0
    assert result.figures["A"] == [None, None, 7.0]  # NaN kept as None: JSON can hold it
    assert best_figure([None, 2.0, 1.5]) == 1.5
    assert best_figure([None, None]) is None


def test_fewer_than_one_round_is_refused() -> None:
    with pytest.raises(ValueError, match="at least 1"):
        best_of_alternating({"A": lambda: 1.0}, 0, float)
    with pytest.raises(argparse.ArgumentTypeError, match="--rounds.*'0'"):
        bench._rounds("0")
    with pytest.raises(argparse.ArgumentTypeError, match="--rounds.*'two'"):
        bench._rounds("two")


def test_rounds_default_and_chosen() -> None:
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    assert BenchPlan(("core",), False, parser.parse_args([]).rounds).rounds == 3
    assert BenchPlan(("core",), True, parser.parse_args(["--quick"]).rounds).rounds == 2
    assert BenchPlan(("core",), True, parser.parse_args(["--rounds", "5"]).rounds).rounds == 5


def _steady_run(daemon_cpu: float, logger_cpu: float) -> dict[str, Any]:
    return {"daemon_cpu_percent": daemon_cpu, "daemon_thread_cpu_percent": {"main": daemon_cpu},
            "peers": {CAN_LOGGER: {"cpu_percent": logger_cpu, "frames_logged": 100,
                                   "daemon_cpu_ratio": daemon_cpu / logger_cpu,
                                   "how": "this process's main thread"}}}


def test_the_daemon_is_reported_at_its_best_run_against_the_peers_best() -> None:
    steady = peer_figures([_steady_run(3.0, 1.0), _steady_run(2.0, 1.6), _steady_run(4.0, 0.8)])
    assert steady["rounds"] == 3
    assert steady["daemon_cpu_percent"] == 2.0
    assert steady["runs_daemon_cpu_percent"] == [3.0, 2.0, 4.0]
    logger = steady["peers"][CAN_LOGGER]
    assert logger["best_cpu_percent"] == 0.8
    assert logger["daemon_ratio"] == pytest.approx(2.0 / 0.8)
    assert logger["runs_daemon_ratio"] == pytest.approx([3.0, 1.25, 5.0])


def test_the_peers_get_the_daemons_filters() -> None:
    filters = [{"can_id": 0x5B0, "can_mask": 0x7FF, "extended": False},
               {"can_id": 0x18FEF100, "can_mask": 0x1FFFFFFF, "extended": True}]
    assert logger_filters(filters) == ["5B0:7FF", "18FEF100:1FFFFFFF"]
    assert candump_spec("vcan0", filters) == "vcan0,5B0:7FF,18FEF100:1FFFFFFF"


@pytest.mark.slow
def test_can_logger_is_measured_beside_the_daemon_on_the_same_frames() -> None:
    steady = bench_daemon.steady_state(2.0)
    assert steady["can_bus"] == "python-can virtual"
    logger = steady["peers"][CAN_LOGGER]
    assert logger["how"] == "this process's main thread"
    assert logger["cpu_percent"] > 0 and logger["daemon_cpu_ratio"] > 0
    # it received every frame the daemon's filters pass: here every frame replayed
    assert logger["frames_logged"] == steady["can_frames"] > 0
    assert len(steady["daemon_thread_cpu_percent"]) == 3


@pytest.mark.slow
def test_the_daemon_can_be_measured_alone() -> None:
    steady = bench_daemon.steady_state(1.0, peers=False)
    assert steady["peers"] == {} and steady["daemon_cpu_percent"] > 0
