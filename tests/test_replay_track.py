"""What replay writes of a drive's GPS: every fix at its recorded time, or resampled when asked."""

from __future__ import annotations

import dataclasses
from datetime import UTC, datetime

import numpy as np
import pytest

from gpsguard.core.geo import LocalFrame
from gpsguard.frames import FrameCodec
from gpsguard.nmea import NmeaReader
from gpsguard_tools import attacks
from gpsguard_tools.drive import Drive
from gpsguard_tools.jitter import jittered_1hz
from gpsguard_tools.replay import drive_events
from gpsguard_tools.replay_cli import attacked_track, labels_document, parse_attack, plan_attacks
from gpsguard_tools.replay_track import gps_track
from gpsguard_tools.synth import synthesize_drive


@pytest.fixture(scope="module")
def consumer() -> Drive:
    return synthesize_drive(3, 3.0, "consumer")


@pytest.fixture(scope="module")
def one_hz(consumer: Drive) -> Drive:
    return jittered_1hz(consumer, np.random.default_rng(7))


def nmea_stamps_s(drive: Drive, rate_hz: float | None = None) -> list[float]:
    """The UTC of each NMEA epoch the drive's replay writes, read back as a daemon reads it."""
    data = b"".join(e.payload for e in drive_events(drive, gps_track(drive, rate_hz), FrameCodec())
                    if e.kind == "nmea" and isinstance(e.payload, bytes))
    reader = NmeaReader()
    epochs = reader.feed(data, 0.0) + reader.flush(1e9)
    return [datetime(e.utc_date.year, e.utc_date.month, e.utc_date.day, tzinfo=UTC).timestamp()
            + e.utc_time_s for e in epochs if e.utc_date is not None]


def test_every_fix_of_a_jittered_1hz_drive_is_written_at_its_time(one_hz: Drive) -> None:
    track = gps_track(one_hz)
    assert np.array_equal(track.t_s, one_hz.gps_t_s)
    stamps = np.array(nmea_stamps_s(one_hz))
    assert stamps.size == one_hz.gps_t_s.size
    assert np.abs(stamps - one_hz.gps_t_s).max() <= 0.005 + 1e-6  # hhmmss.ss, to the nearest
    assert track.counts is not None
    assert track.counts.summary() == (f"GPS: {one_hz.gps_t_s.size} fixes recorded, "
                                      f"{one_hz.gps_t_s.size} written at their recorded times")


def test_a_regular_10hz_drive_writes_the_same_epochs_by_default_as_at_10hz(consumer: Drive) -> None:
    default, at_10 = gps_track(consumer), gps_track(consumer, 10.0)
    for name in ("t_s", "lat_deg", "lon_deg", "speed_mps", "course_deg"):
        assert np.array_equal(getattr(default, name), getattr(at_10, name)), name
    assert at_10.counts is not None and at_10.counts.off_grid == 0
    assert at_10.counts.in_gaps > 0  # the tunnel: not bridged, as before


def test_resampling_interpolates_between_fixes_and_counts_what_it_did(one_hz: Drive) -> None:
    track = gps_track(one_hz, 10.0)
    counts = track.counts
    assert counts is not None and counts.rate_hz == 10.0
    assert counts.written == track.t_s.size == counts.at_fix + counts.interpolated
    assert counts.interpolated > 9 * (one_hz.gps_t_s.size - 10)
    assert counts.off_grid == one_hz.gps_t_s.size - counts.at_fix
    assert counts.in_gaps > 0  # the tunnel
    assert np.allclose(np.diff(track.t_s)[np.diff(track.t_s) < 0.15], 0.1, atol=2e-3)
    frame = LocalFrame(float(one_hz.lat_deg[0]), float(one_hz.lon_deg[0]))
    e, n = frame.to_east_north(track.lat_deg, track.lon_deg)
    fe, fn = frame.to_east_north(one_hz.lat_deg, one_hz.lon_deg)
    assert np.allclose(e, np.interp(track.t_s, one_hz.gps_t_s, fe), atol=1e-6)
    assert np.allclose(n, np.interp(track.t_s, one_hz.gps_t_s, fn), atol=1e-6)
    assert "resampled to 10 Hz" in counts.summary() and "interpolated" in counts.summary()


def test_repeated_and_unsorted_fix_times_are_counted_and_written_once_in_order(
        consumer: Drive) -> None:
    t, lat, lon = consumer.gps_t_s, consumer.lat_deg, consumer.lon_deg
    rows = np.r_[0:50, 51, 50, 52:60, 59, 59, 60:t.size]  # a swapped pair, a fix twice more
    messy = dataclasses.replace(consumer, gps_t_s=t[rows] + np.where(rows == 59, 0.002, 0.0),
                                lat_deg=lat[rows], lon_deg=lon[rows])
    track = gps_track(messy)
    assert track.counts is not None
    assert (track.counts.duplicates, track.counts.out_of_order) == (2, 1)
    assert np.array_equal(track.t_s, t + np.where(np.arange(t.size) == 59, 0.002, 0.0))
    assert np.array_equal(track.lat_deg, gps_track(consumer).lat_deg)
    assert "2 repeat an earlier fix's time" in track.counts.summary()
    assert "1 out of time order" in track.counts.summary()
    stamps = nmea_stamps_s(messy)
    assert len(stamps) == len(set(stamps)) == t.size


def test_attacks_move_the_fixes_written_at_their_recorded_times(one_hz: Drive) -> None:
    (spec,) = plan_attacks(one_hz, [parse_attack("turn-by-turn:onset=60,duration=20")], seed=2)
    clean, attacked = attacked_track(one_hz, []), attacked_track(one_hz, [spec])
    assert np.array_equal(attacked.t_s, one_hz.gps_t_s)
    moved = (attacked.lat_deg != clean.lat_deg) | (attacked.lon_deg != clean.lon_deg)
    assert moved.any()
    assert np.all(attacked.t_s[moved] > spec.onset_s)
    doc = labels_document(one_hz, [spec], attacked)
    assert len(doc["epochs"]) == one_hz.gps_t_s.size
    assert doc["gps_fixes"]["written"] == one_hz.gps_t_s.size and doc["gps_fixes"]["rate_hz"] is None
    first = next(e for e in doc["epochs"] if e["attacked"])
    assert first["t_rel_s"] + doc["t0_unix_s"] > spec.onset_s


def test_attacks_are_resampled_with_the_fixes(consumer: Drive) -> None:
    (spec,) = plan_attacks(consumer, [parse_attack("small-bias:onset=40")], seed=2)
    track = attacked_track(consumer, [spec], 5.0)
    clean = gps_track(consumer, 5.0)
    frame = LocalFrame(float(consumer.lat_deg[0]), float(consumer.lon_deg[0]))
    e, n = frame.to_east_north(track.lat_deg, track.lon_deg)
    ce, cn = frame.to_east_north(clean.lat_deg, clean.lon_deg)
    expected_e, expected_n = attacks.offsets(spec, track.t_s, ce, cn)
    assert np.allclose(e - ce, expected_e, atol=1e-6) and np.allclose(n - cn, expected_n, atol=1e-6)


def test_a_position_jump_no_receiver_could_report_is_written_without_a_speed(
        consumer: Drive) -> None:
    lat = consumer.lat_deg.copy()
    lat[100] += 0.005  # 556 m away for one 0.1 s fix: a glitch in the recording
    glitch = dataclasses.replace(consumer, lat_deg=lat)
    track = gps_track(glitch)
    assert track.counts is not None and track.counts.unknown_speed == 2  # there and back
    assert "2 jump faster than 200 m/s from the fix before" in track.counts.summary()
    data = b"".join(e.payload for e in drive_events(glitch, track, FrameCodec())
                    if e.kind == "nmea" and isinstance(e.payload, bytes))
    reader = NmeaReader()
    epochs = reader.feed(data, 0.0) + reader.flush(1e9)
    assert len(epochs) == consumer.gps_t_s.size
    assert [e.speed_mps is None for e in epochs[99:103]] == [False, True, True, False]
