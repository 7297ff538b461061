"""Synthetic drives: determinism, route realism, and sensor errors within their documented ranges.

The ranges asserted here are the ones in docs/synthetic-drives.md, written out again on purpose:
a change to the generator's ranges must also change this specification.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gpsguard.core.geo import EARTH_RADIUS_M
from gpsguard_tools.drive import Drive
from gpsguard_tools.synth import PROFILES, _simulate_truth, synthesize_drive, synthesize_sessions

F64 = np.ndarray


@pytest.fixture(scope="module")
def long_drive() -> Drive:
    """The one 20-minute session of the suite (hdd-like)."""
    return synthesize_drive(11, 20.0)


@pytest.fixture(scope="module")
def consumer_drive() -> Drive:
    return synthesize_drive(5, 5.0, "consumer")


def _arrays(drive: Drive) -> list[F64]:
    return [drive.speed_t_s, drive.speed_kmh, drive.yaw_t_s, drive.yaw_rate_dps_cw,
            drive.gps_t_s, drive.lat_deg, drive.lon_deg]


def _long_stops(drive: Drive) -> list[dict[str, float]]:
    return [s for s in drive.metadata["stops"] if s["end_s"] - s["start_s"] >= 10.0]


def _gps_error_m(drive: Drive, seed: int, minutes: float) -> tuple[F64, F64]:
    """East and north GPS error (m) of each fix against the truth at its epoch."""
    track = _simulate_truth(seed, minutes)
    index = np.round(drive.gps_t_s * 100).astype(np.int64) - track.start.start_cs
    lat, lon = track.lat_deg[index], track.lon_deg[index]
    north = np.radians(drive.lat_deg - lat) * EARTH_RADIUS_M
    east = np.radians(drive.lon_deg - lon) * EARTH_RADIUS_M * np.cos(np.radians(lat))
    return east, north


def _gps_velocity(drive: Drive, baseline: int) -> tuple[F64, F64, F64]:
    """Mid-times (unix s), speed (m/s) and course (rad, clockwise from north) over ``baseline``."""
    lat0 = np.radians(drive.lat_deg[0])
    north = np.radians(drive.lat_deg) * EARTH_RADIUS_M
    east = np.radians(drive.lon_deg) * EARTH_RADIUS_M * np.cos(lat0)
    de, dn = east[baseline:] - east[:-baseline], north[baseline:] - north[:-baseline]
    dt = drive.gps_t_s[baseline:] - drive.gps_t_s[:-baseline]
    mid = (drive.gps_t_s[baseline:] + drive.gps_t_s[:-baseline]) / 2
    return mid, np.hypot(de, dn) / dt, np.arctan2(de, dn)


def test_same_seed_gives_bit_identical_drive() -> None:
    for profile in PROFILES:
        first, second = synthesize_drive(3, 3.0, profile), synthesize_drive(3, 3.0, profile)
        for a, b in zip(_arrays(first), _arrays(second), strict=True):
            assert a.dtype == np.float64
            assert np.array_equal(a, b)
        assert first.metadata == second.metadata


def test_different_seed_gives_a_different_drive() -> None:
    first, second = synthesize_drive(3, 3.0), synthesize_drive(4, 3.0)
    assert first.metadata["origin_lat_deg"] != second.metadata["origin_lat_deg"]
    assert not np.array_equal(first.speed_kmh[:1000], second.speed_kmh[:1000])


def test_profiles_share_route_and_can_streams() -> None:
    hdd_like, consumer = synthesize_drive(8, 3.0, "hdd-like"), synthesize_drive(8, 3.0, "consumer")
    assert np.array_equal(hdd_like.speed_kmh, consumer.speed_kmh)
    assert np.array_equal(hdd_like.yaw_t_s, consumer.yaw_t_s)
    assert hdd_like.metadata["segments"] == consumer.metadata["segments"]


def test_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="profile"):
        synthesize_drive(1, 3.0, "rtk")
    with pytest.raises(ValueError, match="minutes"):
        synthesize_drive(1, 0.0)
    with pytest.raises(ValueError, match="seed"):
        synthesize_drive(-1, 3.0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_every_drive_starts_parked(seed: int) -> None:
    drive = synthesize_drive(seed, 3.0)
    first_stop = drive.metadata["stops"][0]
    assert first_stop["start_s"] == 0.0 and first_stop["end_s"] >= 5.0
    parked = drive.speed_t_s < drive.metadata["start_unix_s"] + 5.0
    assert np.all(drive.speed_kmh[parked] == 0.0)
    assert np.all(_simulate_truth(seed, 3.0).truth.speed_mps[:500] == 0.0)


def test_twenty_minutes_hold_long_stops_and_every_segment_type(long_drive: Drive) -> None:
    meta = long_drive.metadata
    assert len(_long_stops(long_drive)) >= 4
    assert {s["type"] for s in meta["segments"]} == {"urban", "suburban", "highway"}
    assert any(s["end_s"] - s["start_s"] >= 40.0 for s in meta["moving_stretches"])
    assert meta["segments"][0]["start_s"] == 0.0 and meta["segments"][-1]["end_s"] == 1200.0
    for stop in meta["stops"]:
        assert stop["end_unix_s"] - stop["start_unix_s"] == pytest.approx(stop["duration_s"])
    for seed in range(20, 26):
        truth = _simulate_truth(seed, 20.0).truth
        assert sum(s.end_s - s.start_s >= 10.0 for s in truth.standstills()) >= 4
        assert {s.kind for s in truth.segments} == {"urban", "suburban", "highway"}


def test_standstills_show_in_the_speedometer(long_drive: Drive) -> None:
    for stop in _long_stops(long_drive):
        inside = ((long_drive.speed_t_s > stop["start_unix_s"] + 0.5)
                  & (long_drive.speed_t_s < stop["end_unix_s"]))
        assert np.all(long_drive.speed_kmh[inside] == 0.0)


@pytest.mark.parametrize("seed, minutes", [(0, 20.0), (1, 20.0), (2, 4.0), (3, 4.0)])
def test_motion_is_physically_bounded(seed: int, minutes: float) -> None:
    truth = _simulate_truth(seed, minutes).truth
    assert truth.speed_mps.min() >= 0.0
    assert truth.speed_mps.max() <= 120.0 / 3.6 + 1e-9
    assert truth.accel_mps2.max() <= 2.5
    assert truth.accel_mps2.min() >= -3.5
    assert np.abs(np.diff(truth.speed_mps)).max() <= 3.5 * 0.01  # no jumps at 100 Hz
    assert np.abs(np.diff(truth.accel_mps2)).max() <= 0.05  # smooth: jerk <= 5 m/s^3
    assert np.abs(truth.lateral_accel_mps2).max() <= 3.0


def test_gps_track_speed_is_plausible(long_drive: Drive) -> None:
    _, speed_mps, _ = _gps_velocity(long_drive, 100)
    assert speed_mps.max() <= 121.0 / 3.6
    assert speed_mps.max() >= 80.0 / 3.6


def test_recorded_errors_lie_in_documented_ranges() -> None:
    for seed in range(12):
        errors = synthesize_drive(seed, 1.0, PROFILES[seed % 2]).metadata["sensor_errors"]
        speedo, yaw, gps, can = (errors["speedometer"], errors["yaw_rate"], errors["gps"],
                                 errors["can_timing"])
        assert 0.005 <= speedo["scale_error"] <= 0.03
        assert 0.8 <= speedo["zero_below_kmh"] <= 1.2
        assert 0.020 <= speedo["lag_s"] <= 0.050
        assert 0.04 <= speedo["noise_sigma_kmh"] <= 0.06
        assert 0.05 <= abs(yaw["bias_dps"]) <= 0.5
        assert 0.005 <= abs(yaw["scale_error"]) <= 0.015
        assert 0.08 <= yaw["noise_sigma_dps"] <= 0.12
        assert 180.0 <= yaw["drift_tau_s"] <= 600.0
        assert 0.0008 <= can["jitter_sigma_s"] <= 0.0012
        if gps["profile"] == "hdd-like":
            assert gps["rate_hz"] == 100 and 0.01 <= gps["white_sigma_m"] <= 0.03
        else:
            assert gps["rate_hz"] == 10 and 0.5 <= gps["markov_sigma_m"] <= 3.0
            assert 30.0 <= gps["markov_tau_s"] <= 120.0


def test_metadata_is_json(long_drive: Drive, consumer_drive: Drive) -> None:
    for drive in (long_drive, consumer_drive):
        assert json.loads(json.dumps(drive.metadata)) == drive.metadata
        assert drive.metadata["generator"].startswith("gpsguard synth ")


def test_speedometer_over_reads_by_the_recorded_scale(long_drive: Drive) -> None:
    mid, gps_speed, _ = _gps_velocity(long_drive, 100)
    mid, gps_speed = mid[::100], gps_speed[::100]
    cum = np.concatenate(([0.0], np.cumsum(long_drive.speed_kmh)))
    lo = np.searchsorted(long_drive.speed_t_s, mid - 0.5)
    hi = np.searchsorted(long_drive.speed_t_s, mid + 0.5)
    speedo_mps = (cum[hi] - cum[lo]) / (hi - lo) / 3.6
    cruising = (gps_speed > 10.0) & (np.abs(np.gradient(gps_speed)) < 0.05)
    assert cruising.sum() > 100
    ratio = float(np.median(speedo_mps[cruising] / gps_speed[cruising]))
    assert 1.005 <= ratio <= 1.03
    scale = long_drive.metadata["sensor_errors"]["speedometer"]["scale_error"]
    assert ratio == pytest.approx(1.0 + scale, abs=0.002)


def test_speedometer_is_quantised_and_blind_at_a_crawl(long_drive: Drive) -> None:
    hundredths = long_drive.speed_kmh * 100
    assert np.allclose(hundredths, np.round(hundredths), atol=1e-6)
    threshold = long_drive.metadata["sensor_errors"]["speedometer"]["zero_below_kmh"]
    moving = long_drive.speed_kmh[long_drive.speed_kmh > 0]
    assert moving.min() >= threshold - 0.25  # only noise can take a reading below it


def test_right_turn_in_gps_track_gives_positive_yaw(long_drive: Drive) -> None:
    mid, speed_mps, course = _gps_velocity(long_drive, 50)
    course = np.unwrap(course[::50])
    mid, speed_mps = mid[::50], speed_mps[::50]
    course_rate_dps = np.degrees(np.diff(course) / np.diff(mid))
    at = (mid[1:] + mid[:-1]) / 2
    yaw_dps = np.interp(at, long_drive.yaw_t_s, long_drive.yaw_rate_dps_cw)
    moving = np.minimum(speed_mps[1:], speed_mps[:-1]) > 3.0
    right, left = moving & (course_rate_dps > 5.0), moving & (course_rate_dps < -5.0)
    assert right.sum() > 5 and left.sum() > 5
    assert np.median(yaw_dps[right]) > 4.0 and np.median(yaw_dps[left]) < -4.0
    assert np.corrcoef(course_rate_dps[moving], yaw_dps[moving])[0, 1] > 0.95


def test_yaw_bias_shows_at_standstill(long_drive: Drive) -> None:
    yaw = long_drive.metadata["sensor_errors"]["yaw_rate"]
    hundredths = long_drive.yaw_rate_dps_cw * 100
    assert np.allclose(hundredths, np.round(hundredths), atol=1e-6)
    for stop in _long_stops(long_drive):
        inside = ((long_drive.yaw_t_s > stop["start_unix_s"])
                  & (long_drive.yaw_t_s < stop["end_unix_s"]))
        mean = float(long_drive.yaw_rate_dps_cw[inside].mean())
        assert mean == pytest.approx(yaw["bias_dps"], abs=4 * yaw["drift_sigma_dps"] + 0.03)


def test_can_timestamps_are_jittered_and_strictly_increasing(long_drive: Drive) -> None:
    sigma = long_drive.metadata["sensor_errors"]["can_timing"]["jitter_sigma_s"]
    start = long_drive.metadata["start_unix_s"]
    for t_s in (long_drive.speed_t_s, long_drive.yaw_t_s):
        step = np.diff(t_s)
        assert step.min() > 0.0
        assert step.mean() == pytest.approx(0.01, abs=1e-5)
        assert step.std() == pytest.approx(np.sqrt(2) * sigma, rel=0.1)
        assert start <= t_s[0] and t_s[-1] <= start + 1200.0


def test_hdd_like_gps_is_centimetre_level_at_100_hz(long_drive: Drive) -> None:
    epochs = long_drive.gps_t_s * 100
    assert np.abs(epochs - np.round(epochs)).max() < 1e-4
    assert np.allclose(np.diff(long_drive.gps_t_s), 0.01, atol=1e-5)
    east, north = _gps_error_m(long_drive, 11, 20.0)
    sigma = long_drive.metadata["sensor_errors"]["gps"]["white_sigma_m"]
    for axis in (east, north):
        assert axis.std() == pytest.approx(sigma, rel=0.05)
        assert np.abs(axis).max() < 6 * sigma


def test_consumer_gps_is_10_hz_with_a_tunnel_gap(consumer_drive: Drive) -> None:
    meta = consumer_drive.metadata
    epochs = consumer_drive.gps_t_s * 10
    assert np.abs(epochs - np.round(epochs)).max() < 1e-5
    step = np.diff(consumer_drive.gps_t_s)
    assert np.median(step) == pytest.approx(0.1)
    assert len(meta["gps_outages"]) >= 1
    for outage in meta["gps_outages"]:
        assert 10.0 <= outage["end_s"] - outage["start_s"] <= 120.0
        inside = ((consumer_drive.gps_t_s >= outage["start_unix_s"])
                  & (consumer_drive.gps_t_s <= outage["end_unix_s"]))
        assert not inside.any()
        assert step.max() >= outage["end_s"] - outage["start_s"]
        kinds = [s["type"] for s in meta["segments"]
                 if s["start_s"] <= outage["start_s"] and outage["end_s"] <= s["end_s"]]
        assert kinds and kinds[0] in ("highway", "suburban")


def test_consumer_gps_error_is_metre_level_with_urban_multipath() -> None:
    drives = {seed: synthesize_drive(seed, 20.0, "consumer") for seed in range(3)}
    events = 0
    for seed, drive in drives.items():
        east, north = _gps_error_m(drive, seed, 20.0)
        assert 0.2 < np.sqrt(np.mean(east**2 + north**2)) < 15.0
        for jump in drive.metadata["gps_multipath"]:
            events += 1
            assert 2.0 <= np.hypot(jump["east_m"], jump["north_m"]) <= 10.0
            assert any(s["type"] == "urban" and s["start_s"] <= jump["start_s"]
                       and jump["end_s"] <= s["end_s"] for s in drive.metadata["segments"])
            t = drive.gps_t_s
            during = (t >= jump["start_unix_s"]) & (t < jump["end_unix_s"])
            before = (t >= jump["start_unix_s"] - 1.0) & (t < jump["start_unix_s"])
            if during.sum() < 5 or before.sum() < 5:
                continue  # overlaps another event or the drive start
            shift = east[during].mean() - east[before].mean()
            assert shift == pytest.approx(jump["east_m"], abs=1.5)
    assert events >= 3


def test_synthesize_sessions_writes_readable_hdd_sessions(tmp_path: Path) -> None:
    from gpsguard_tools import hdd
    done: list[int] = []
    dirs = synthesize_sessions(tmp_path, 2, 2.0, "consumer", seed=4, progress=done.append)
    assert [d.name for d in dirs] == ["consumer-s4-000", "consumer-s4-001"]
    assert done == [1, 2]
    for i, session_dir in enumerate(dirs):
        expected = synthesize_drive(4000 + i, 2.0, "consumer")
        drive, _ = hdd.read_drive(session_dir)
        assert drive.metadata == json.loads(json.dumps(expected.metadata))
        assert drive.metadata["seed"] == 4000 + i
        for got, want in zip(_arrays(drive), _arrays(expected), strict=True):
            assert got.shape == want.shape
            assert np.allclose(got, want, rtol=0.0, atol=1e-6)
