"""The real-vehicle path on a real capture: 60 s of a 2017 Toyota RAV4 (comma2k19).

The fixture in tests/data/comma2k19-rav4/ is described in its README.md and in
docs/real-capture.md; tests/data/toyota.toml maps its DBC onto gpsguard's inputs. The
reference values come from ``expected.json``, which the converter computed with cantools
from the full opendbc DBC; the numbers written out below are the facts of this drive.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest

from gpsguard.config import Config, load_config
from gpsguard.core.geo import EARTH_RADIUS_M
from gpsguard.nmea import GpsEpoch, NmeaReader
from gpsguard.runtime.assemble import input_decoder
from gpsguard.runtime.can_input import CanDecoder
from gpsguard_tools.comma2k19 import FILES, extract_dbc, toyota_checksum, utc_offset_us

DATA = Path(__file__).parent / "data"
FIXTURE = DATA / "comma2k19-rav4"
CONFIG = DATA / "toyota.toml"
SPEED_ID, KINEMATICS_ID = 0xB4, 0x24
KMH_TO_MPS = 1.0 / 3.6
DEG_TO_RAD = math.pi / 180.0


@pytest.fixture(scope="module")
def expected() -> dict[str, Any]:
    with open(FIXTURE / "expected.json") as fh:
        data: dict[str, Any] = json.load(fh)
    return data


@pytest.fixture(scope="module")
def config() -> Config:
    return load_config(CONFIG)


@pytest.fixture(scope="module")
def frames() -> list[can.Message]:
    return list(can.LogReader(FIXTURE / "rav4.log"))


@pytest.fixture(scope="module")
def decoder(config: Config) -> CanDecoder:
    return input_decoder(config)


@pytest.fixture(scope="module")
def epochs() -> list[GpsEpoch]:
    reader = NmeaReader()
    out = reader.feed((FIXTURE / "rav4.nmea").read_bytes(), 0.0) + reader.flush(math.inf)
    assert reader.stats.bad_sentences == 0, reader.stats.examples
    assert reader.rate_hz == 10.0
    assert reader.learnt_types == frozenset({"RMC", "GGA"})
    return out


def _decoded(decoder: CanDecoder, frame: can.Message, kind: str) -> float:
    samples = decoder.decode(frame)
    assert [s.kind for s in samples] == [kind]
    return samples[0].value


def _reference_frame(frames: list[can.Message], record: dict[str, Any], frame_id: int) -> can.Message:
    """The frame of ``record`` in the log, checked to be the one the converter chose."""
    frame = frames[record["line"]]
    assert frame.arbitration_id == frame_id
    assert frame.timestamp == pytest.approx(record["timestamp"], abs=5e-7)
    assert bytes(frame.data).hex().upper() == record["data"]
    return frame


def _utc_s(epoch: GpsEpoch) -> float:
    assert epoch.utc_date is not None
    midnight = datetime(epoch.utc_date.year, epoch.utc_date.month, epoch.utc_date.day, tzinfo=UTC)
    return midnight.timestamp() + epoch.utc_time_s


# (a) the Toyota mapping decodes the real frames


def test_config_maps_toyota_speed_and_yaw_rate(config: Config) -> None:
    assert config.can.dbc == FIXTURE / "toyota_subset.dbc"
    assert (config.can.speed.message, config.can.speed.signal) == ("SPEED", "SPEED")
    assert (config.can.yaw_rate.message, config.can.yaw_rate.signal) == ("KINEMATICS", "YAW_RATE")
    assert config.can.speed.mps_per_unit == pytest.approx(KMH_TO_MPS)
    assert config.can.yaw_rate.rps_per_unit == pytest.approx(+DEG_TO_RAD)


def test_log_holds_only_the_two_ids_with_the_expected_counts(
        frames: list[can.Message], expected: dict[str, Any]) -> None:
    counts = Counter(f"0x{f.arbitration_id:03X}" for f in frames)
    assert counts == expected["frames"]["count_by_id"] == {"0x0B4": 2487, "0x024": 4974}
    assert {f.channel for f in frames} == {"can0"}
    assert all(f.dlc == 8 and not f.is_extended_id and not f.is_fd for f in frames)
    times = [f.timestamp for f in frames]
    assert times == sorted(times)
    assert times[0] == pytest.approx(expected["frames"]["first_timestamp"], abs=5e-7)
    assert times[-1] == pytest.approx(expected["frames"]["last_timestamp"], abs=5e-7)
    assert 59.9 < times[-1] - times[0] < 60.1


def test_every_frame_decodes_and_nothing_is_dropped(frames: list[can.Message], decoder: CanDecoder) -> None:
    kinds = Counter(s.kind for f in frames for s in decoder.decode(f))
    assert kinds == {"speed": 2487, "yaw_rate": 4974}
    assert decoder.bad_total == 0, decoder.bad


def test_every_speed_frame_passes_the_toyota_checksum(frames: list[can.Message]) -> None:
    speed = [bytes(f.data) for f in frames if f.arbitration_id == SPEED_ID]
    assert speed and all(toyota_checksum(SPEED_ID, data) == data[7] for data in speed)


def test_speed_decodes_to_mps_as_cantools_does(frames: list[can.Message], expected: dict[str, Any],
                                               config: Config) -> None:
    decoder = input_decoder(config)
    for record in expected["samples"]["SPEED"]:
        assert record["unit"] == "km/h"
        frame = _reference_frame(frames, record, SPEED_ID)
        assert _decoded(decoder, frame, "speed") == pytest.approx(record["value"] * KMH_TO_MPS, abs=1e-9)


def test_speed_agrees_with_the_loggers_wheel_speed(frames: list[can.Message], expected: dict[str, Any],
                                                   config: Config) -> None:
    """The logger's CAN_speed_value is the wheel-speed mean; the dash SPEED reads about 2 % above it."""
    decoder = input_decoder(config)
    for record in expected["samples"]["SPEED"]:
        speed_mps = _decoded(decoder, _reference_frame(frames, record, SPEED_ID), "speed")
        assert abs(record["logger_dt_s"]) < 0.012
        assert 1.01 < speed_mps / record["logger_speed_mps"] < 1.035


def test_yaw_rate_decodes_to_rad_s_positive_left(frames: list[can.Message], expected: dict[str, Any],
                                                 config: Config) -> None:
    decoder = input_decoder(config)
    records = expected["samples"]["KINEMATICS"]
    # Both signs are among the references, so a flipped sign cannot pass.
    assert min(r["value"] for r in records) < -1.0 and max(r["value"] for r in records) > 0.1
    for record in records:
        assert record["unit"] == "deg/s"
        frame = _reference_frame(frames, record, KINEMATICS_ID)
        assert _decoded(decoder, frame, "yaw_rate") == pytest.approx(record["value"] * DEG_TO_RAD, abs=1e-9)


def test_decoded_values_lie_in_this_drives_range(frames: list[can.Message], decoder: CanDecoder) -> None:
    samples = [s for f in frames for s in decoder.decode(f)]
    speed = [s.value for s in samples if s.kind == "speed"]
    yaw = [s.value for s in samples if s.kind == "yaw_rate"]
    assert min(speed) > 7.5 and max(speed) < 21.0
    assert min(yaw) > -2.3 * DEG_TO_RAD and max(yaw) < 0.45 * DEG_TO_RAD


# (b) the generated NMEA


def test_nmea_gives_one_valid_10hz_epoch_per_fix(epochs: list[GpsEpoch], expected: dict[str, Any]) -> None:
    assert len(epochs) == expected["fixes"]["count"] == 579
    assert all(e.valid and e.sentence_types == ("RMC", "GGA") for e in epochs)
    intervals = np.diff([e.utc_time_s for e in epochs])
    assert np.median(intervals) == pytest.approx(0.1)
    assert intervals.min() == pytest.approx(0.1) and intervals.max() == pytest.approx(0.2)


def test_nmea_positions_match_the_fixes_to_a_centimetre(epochs: list[GpsEpoch],
                                                        expected: dict[str, Any]) -> None:
    fixes = expected["fixes"]
    records = [fixes["first"], *fixes["samples"], fixes["last"]]
    assert records[-1]["index"] == len(epochs) - 1
    for fix in records:
        epoch = epochs[fix["index"]]
        assert epoch.lat_deg is not None and epoch.lon_deg is not None
        north_m = math.radians(epoch.lat_deg - fix["lat_deg"]) * EARTH_RADIUS_M
        east_m = (math.radians(epoch.lon_deg - fix["lon_deg"]) * EARTH_RADIUS_M
                  * math.cos(math.radians(fix["lat_deg"])))
        assert math.hypot(north_m, east_m) < 0.01
        assert epoch.utc_time_s == pytest.approx(fix["nmea_time_of_day_s"], abs=1e-6)
        assert _utc_s(epoch) == pytest.approx(fix["utc_ms"] / 1000.0, abs=0.006)
        assert epoch.speed_mps == pytest.approx(fix["speed_mps"], abs=1e-3)
        assert epoch.course_deg == pytest.approx(fix["bearing_deg"], abs=0.006)
        assert epoch.altitude_m == pytest.approx(fix["altitude_m"], abs=0.06)


def test_every_step_between_epochs_agrees_with_the_speed(epochs: list[GpsEpoch]) -> None:
    """Checks every fix, not only the sampled ones: in this drive the u-blox track moves by the
    mean of its two speeds times the interval to within 4 cm at each step."""
    lat = np.radians(np.array([e.lat_deg for e in epochs], dtype=float))
    lon = np.radians(np.array([e.lon_deg for e in epochs], dtype=float))
    speed = np.array([e.speed_mps for e in epochs], dtype=float)
    dt_s = np.diff([e.utc_time_s for e in epochs])
    step_m = EARTH_RADIUS_M * np.hypot(np.diff(lat), np.diff(lon) * np.cos(lat[:-1]))
    assert np.abs(step_m - (speed[1:] + speed[:-1]) / 2 * dt_s).max() < 0.1


def test_can_and_gps_share_one_time_base(frames: list[can.Message], decoder: CanDecoder,
                                         epochs: list[GpsEpoch]) -> None:
    """At the same UTC time the CAN speed matches the GPS speed: a clock shift of 0.5 s would not."""
    speed = [(f.timestamp, s.value) for f in frames for s in decoder.decode(f) if s.kind == "speed"]
    can_t, can_mps = np.array(speed).T
    gps_t = np.array([_utc_s(e) for e in epochs])
    gps_mps = np.array([e.speed_mps for e in epochs], dtype=float)
    assert can_t[0] < gps_t[0] and gps_t[-1] < can_t[-1]
    at_fix = np.interp(gps_t, can_t, can_mps)
    scale = float(np.median(at_fix / gps_mps))
    assert 1.0 < scale < 1.03
    assert np.percentile(np.abs(at_fix / scale - gps_mps), 95) < 0.5


# (c) the fixture itself


def test_fixture_files_are_present_and_small() -> None:
    sizes = {name: (FIXTURE / name).stat().st_size for name in FILES}
    assert all(size > 0 for size in sizes.values()), sizes
    assert sum(sizes.values()) < 2_000_000


def test_licence_names_both_mit_sources() -> None:
    text = (FIXTURE / "LICENSE").read_text()
    assert "comma2k19" in text and "Copyright (c) 2018 comma.ai" in text
    assert "opendbc" in text and "Copyright (c) 2020, Comma.ai, Inc." in text
    assert text.count("Permission is hereby granted, free of charge") == 2


def test_subset_dbc_holds_the_two_messages_and_names_its_licence() -> None:
    path = FIXTURE / "toyota_subset.dbc"
    db = cantools.database.load_file(path, strict=False)
    assert isinstance(db, cantools.database.can.Database)
    assert sorted((m.frame_id, m.name, m.length) for m in db.messages) == [
        (KINEMATICS_ID, "KINEMATICS", 8), (SPEED_ID, "SPEED", 8)]
    yaw = db.get_message_by_name("KINEMATICS").get_signal_by_name("YAW_RATE")
    assert (yaw.scale, yaw.offset, yaw.unit) == (0.244, -125, "deg/s")
    assert "Copyright (c) 2020, Comma.ai, Inc." in path.read_text()


def test_dbc_extraction_keeps_a_subset_unchanged_and_drops_the_rest() -> None:
    text = (FIXTURE / "toyota_subset.dbc").read_text()
    note = text.split('CM_ "', 1)[1].split('";', 1)[0]
    assert extract_dbc(text, [SPEED_ID, KINEMATICS_ID], note) == text
    only_speed = cantools.database.load_string(extract_dbc(text, [SPEED_ID], note), strict=False)
    assert isinstance(only_speed, cantools.database.can.Database)
    assert [m.name for m in only_speed.messages] == ["SPEED"]


def test_utc_offset_is_the_median_of_utc_minus_receive_time() -> None:
    receive_s = np.array([100.0, 100.1, 100.2])
    utc_ms = np.array([5_000_050.0, 5_000_100.0, 5_000_260.0])
    assert utc_offset_us(receive_s, utc_ms) == 4_900_050_000


def test_readme_says_how_to_regenerate() -> None:
    text = (FIXTURE / "README.md").read_text()
    assert "python -m gpsguard_tools.comma2k19" in text
    assert "Example_1/b0c9d2329ad1606b|2018-08-02--08-34-47/40" in text
