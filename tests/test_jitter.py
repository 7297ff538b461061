"""Real-logger fix times from a synthetic drive: 1 Hz, receive latency, polling."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from gpsguard_tools import hdd
from gpsguard_tools.drive import Drive
from gpsguard_tools.jitter import at_rate, jitter_fixes, jittered_1hz, poll_fixes, polled
from gpsguard_tools.synth import synthesize_drive


@pytest.fixture(scope="module")
def consumer() -> Drive:
    return synthesize_drive(3, 2.0, "consumer")


def test_at_rate_keeps_the_fixes_on_the_slower_grid(consumer: Drive) -> None:
    one_hz = at_rate(consumer, 1.0)
    assert 100 <= one_hz.gps_t_s.size <= 121  # 2 min at 1 Hz, less the tunnel
    assert np.allclose(one_hz.gps_t_s, np.round(one_hz.gps_t_s), atol=1e-6)
    same = np.isin(consumer.gps_t_s, one_hz.gps_t_s)
    assert np.array_equal(consumer.lat_deg[same], one_hz.lat_deg)
    assert np.array_equal(consumer.speed_t_s, one_hz.speed_t_s)
    off_grid = dataclasses.replace(one_hz, gps_t_s=one_hz.gps_t_s + 0.5)
    with pytest.raises(ValueError, match="no fix lies on the 1 Hz grid"):
        at_rate(off_grid, 1.0)


def test_jitter_moves_times_within_the_limit_and_keeps_positions_and_order(consumer: Drive) -> None:
    moved = jitter_fixes(consumer, np.random.default_rng(1), sd_s=0.02, max_s=0.05)
    shift = moved.gps_t_s - consumer.gps_t_s
    assert np.array_equal(moved.lat_deg, consumer.lat_deg)
    assert np.abs(shift).max() <= 0.05 + 1e-6
    assert 0.01 < np.std(shift) < 0.03
    wide = jitter_fixes(consumer, np.random.default_rng(1), sd_s=0.1, max_s=0.08)
    assert np.all(np.diff(wide.gps_t_s) > 0.999e-3)  # 10 Hz with ±80 ms would cross
    assert moved.metadata["receive_times"] == [
        {"step": "jitter_fixes", "sd_s": 0.02, "max_s": 0.05}]


def test_a_jittered_1hz_drive_looks_like_a_loggers(consumer: Drive) -> None:
    drive = jittered_1hz(consumer, np.random.default_rng(2))
    interval = np.diff(drive.gps_t_s)
    assert 0.98 < np.median(interval) < 1.02 and interval.min() > 0.89
    off_grid = np.abs(drive.gps_t_s - np.round(drive.gps_t_s, 1))
    assert np.mean(off_grid > 1e-3) > 0.9  # almost no fix on a 0.1 s epoch any more
    assert [s["step"] for s in drive.metadata["receive_times"]] == ["at_rate", "jitter_fixes"]


def test_polling_stamps_the_latest_fix_with_the_polls_time(consumer: Drive) -> None:
    drive = polled(consumer, np.random.default_rng(3))
    interval = np.diff(drive.gps_t_s)
    assert interval.min() >= 0.14 and np.sort(interval)[-2] <= 0.44  # and one across the tunnel
    source = np.searchsorted(consumer.gps_t_s, drive.gps_t_s, side="right") - 1
    assert np.array_equal(drive.lat_deg, consumer.lat_deg[source])
    assert np.all(drive.gps_t_s - consumer.gps_t_s[source] <= 0.15)


def test_polling_through_an_outage_records_no_fix(consumer: Drive) -> None:
    (tunnel,) = consumer.metadata["gps_outages"]
    drive = polled(consumer, np.random.default_rng(3))
    inside = (drive.gps_t_s > tunnel["start_unix_s"] + 0.15) & (drive.gps_t_s < tunnel["end_unix_s"])
    assert not inside.any()


def test_polling_a_slower_receiver_repeats_its_positions(consumer: Drive) -> None:
    drive = poll_fixes(at_rate(consumer, 1.0), np.random.default_rng(4))
    repeated = (np.diff(drive.lat_deg) == 0) & (np.diff(drive.lon_deg) == 0)
    assert repeated.mean() > 0.5
    with pytest.raises(ValueError, match="min_interval_s"):
        poll_fixes(consumer, np.random.default_rng(4), 0.5, 0.2)


def test_the_results_are_seeded_and_written_as_hdd_sessions(consumer: Drive, tmp_path: Path) -> None:
    a = polled(jittered_1hz(consumer, np.random.default_rng(5)), np.random.default_rng(6))
    b = polled(jittered_1hz(consumer, np.random.default_rng(5)), np.random.default_rng(6))
    assert np.array_equal(a.gps_t_s, b.gps_t_s)
    hdd.write_drive(a, tmp_path / "s")
    back, _ = hdd.read_drive(tmp_path / "s")
    assert np.allclose(back.gps_t_s, a.gps_t_s, atol=1e-8)
    assert back.metadata["receive_times"] == a.metadata["receive_times"]
