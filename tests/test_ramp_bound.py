"""gpsguard ramp-bound: the earliest epoch any detector could flag a ramped attack."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gpsguard_tools import attacks
from gpsguard_tools.ramp_bound import (
    crawl_speed_mps,
    noise_z,
    session_bounds,
    stop_speed_mps,
    summary,
)
from gpsguard_tools.synth import synthesize_sessions


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synthesize_sessions(tmp_path_factory.mktemp("rb"), 1, 8.0, "hdd-like", 21)[0]


def test_one_false_alarm_an_hour_at_ten_tests_a_second_is_z_4_03() -> None:
    assert noise_z() == pytest.approx(4.03, abs=0.01)
    assert noise_z(100.0) == pytest.approx(2.33, abs=0.01)


def test_stop_speed_is_the_cosine_ramp_with_its_peak_acceleration() -> None:
    spec = attacks.AttackSpec("stop", 10.0, math.pi * 6.0 / (2.0 * 2.0), 5.0, 6.0)
    t = np.array([9.0, 10.0, 10.0 + spec.ramp_s / 2.0, 10.0 + spec.ramp_s, 30.0])
    np.testing.assert_allclose(stop_speed_mps(spec, t), [0.0, 0.0, 3.0, 6.0, 6.0], atol=1e-12)
    slope = np.diff(stop_speed_mps(spec, t[2] + np.array([0.0, 1e-6]))) / 1e-6
    assert slope[0] == pytest.approx(2.0, rel=1e-4)


def test_the_crawl_speed_is_the_sessions_speedometer_cut_off(session: Path,
                                                             tmp_path: Path) -> None:
    v0 = crawl_speed_mps(session)
    assert v0 is not None and 0.8 / 3.6 / 1.03 <= v0 <= 1.2 / 3.6 / 1.005
    assert crawl_speed_mps(tmp_path) is None  # a real drive records no cut-off


def test_no_run_can_be_flagged_before_its_onset_nor_every_epoch_caught(session: Path) -> None:
    bounds = session_bounds(session, 0, ("turn-by-turn", "stop", "overshoot"), 2, 0)
    assert {b.kind for b in bounds} == {"turn-by-turn", "stop", "overshoot"}
    for b in bounds:
        assert b.noise_delay_s >= 0.0 and b.missed_epochs >= 1
        assert 0.0 < b.best_sensitivity < 1.0 and b.best_accuracy > b.best_sensitivity
        if b.kind == "stop":
            # the fake drive-off must outrun the crawl the speedometer cannot see
            assert b.crawl_delay_s is not None and b.crawl_delay_s > 0.3
            assert b.delay_s == max(b.noise_delay_s, b.crawl_delay_s)
    table = summary(bounds)
    assert table["stop"]["runs"] == sum(b.kind == "stop" for b in bounds)
