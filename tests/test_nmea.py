"""The NMEA reader and gps-check, as specified in docs/gps-input.md.

The fixtures in tests/data/nmea/ are described, with the counts asserted here, in its README.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import random
from collections.abc import Callable
from datetime import UTC, date, datetime, timedelta, timezone
from pathlib import Path
from types import ModuleType

import pytest

from gpsguard import cli
from gpsguard.commands import gps_check
from gpsguard.errors import EX_DATAERR, EX_NOINPUT, EX_UNAVAILABLE
from gpsguard.nmea import BAD_KINDS, KNOT_MPS, GpsEpoch, NmeaConfig, NmeaReader
from gpsguard_tools.nmea_writer import format_gga, format_gst, format_rmc, format_vtg, with_checksum

DATA = Path(__file__).parent / "data" / "nmea"
FIXTURES = ("ublox_10hz.nmea", "sirf_1hz.nmea", "dirty.nmea")
START = datetime(2024, 5, 1, 12, 0, 0, tzinfo=UTC)
LAT, LON = 48.1173, 11.516667


def _epoch_text(i: int, rate_hz: float = 10.0, *, fix: bool = True, talker: str = "GP",
                vtg: bool = True) -> str:
    """RMC, VTG, GGA and a GSA of epoch i of a straight drive north at 10 m/s."""
    t = START + timedelta(seconds=i / rate_hz)
    lat = LAT + i / rate_hz * 10.0 / 111_195.0
    text = format_rmc(t, lat, LON, 10.0, 0.0, fix_valid=fix, talker=talker)
    if vtg:
        text += format_vtg(10.0, 0.0, fix_valid=fix, talker=talker)
    text += format_gga(t, lat, LON, fix_valid=fix, talker=talker)
    return text + with_checksum(f"{talker}GSA,A,3,01,02,03,04,,,,,,,,,1.5,0.9,1.2")


def _stream(n: int, rate_hz: float = 10.0, **kwargs: bool) -> bytes:
    return "".join(_epoch_text(i, rate_hz, **kwargs) for i in range(n)).encode("ascii")  # type: ignore[arg-type]


def _feed_all(reader: NmeaReader, data: bytes, receive_s: float = 0.0) -> list[GpsEpoch]:
    return reader.feed(data, receive_s) + reader.flush(math.inf)


def _lines(data: bytes) -> list[bytes]:
    return data.splitlines(keepends=True)


def _distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    north = math.radians(lat2 - lat1) * 6_371_000.0
    east = math.radians(lon2 - lon1) * 6_371_000.0 * math.cos(math.radians(lat1))
    return math.hypot(north, east)


# --- framing: chunking, line endings, garbage, bounded buffer ---------------------------------


@pytest.mark.parametrize("name", FIXTURES)
def test_chunking_does_not_change_the_epochs(name: str) -> None:
    data = (DATA / name).read_bytes()
    whole = NmeaReader()
    expected = _feed_all(whole, data)
    byte_by_byte = NmeaReader()
    got = [e for i in range(len(data)) for e in byte_by_byte.feed(data[i:i + 1], 0.0)]
    got += byte_by_byte.flush(math.inf)
    rng = random.Random(7)
    chunked = NmeaReader()
    pos, got_chunked = 0, []
    while pos < len(data):
        size = rng.randint(1, 200)
        got_chunked += chunked.feed(data[pos:pos + size], 0.0)
        pos += size
    got_chunked += chunked.flush(math.inf)
    assert len(expected) > 10
    assert got == expected
    assert got_chunked == expected
    assert byte_by_byte.stats == whole.stats == chunked.stats


@pytest.mark.parametrize("ending", ["\r\n", "\n", "\r"])
def test_every_line_ending_reads_the_same(ending: str) -> None:
    data = _stream(6).decode().replace("\r\n", ending).encode()
    epochs = _feed_all(NmeaReader(), data)
    assert [e.utc_time_s for e in epochs] == pytest.approx([43200.0 + i / 10 for i in range(6)])
    assert all(e.sentence_types == ("RMC", "VTG", "GGA") for e in epochs)


def test_leading_blanks_and_blank_lines_are_not_garbage() -> None:
    data = b"\r\n   \r\n\t" + b"  ".join(_lines(_stream(3)))
    reader = NmeaReader()
    assert len(_feed_all(reader, data)) == 3
    assert reader.stats.garbage_bytes == 0
    assert reader.stats.bad_sentences == 0


def test_binary_protocols_between_sentences_are_counted_as_garbage() -> None:
    ubx = b"\xb5\x62\x01\x07\x04\x00\x24\x00\x11\x22\x9a\xbc"  # contains a '$'
    rtcm = b"\xd3\x00\x03\x4c\xe0\x00\xed\xed\xd6"
    lines = _lines(_stream(3))
    data = lines[0] + ubx + b"".join(lines[1:6]) + rtcm + b"".join(lines[6:])
    reader = NmeaReader()
    epochs = _feed_all(reader, data)
    assert len(epochs) == 3
    assert reader.stats.garbage_bytes == len(ubx) + len(rtcm)
    assert reader.stats.bad_sentences == 0


def test_a_stream_without_line_endings_keeps_the_buffer_bounded() -> None:
    reader = NmeaReader()
    reader.feed(b"$GPGGA,", 0.0)
    for _ in range(1000):
        reader.feed(b"1234567890" * 100, 0.0)
        assert reader.buffered_bytes <= reader.config.max_line_chars
    assert reader.stats.overlong == 1
    epochs = _feed_all(reader, b"\r\n" + _stream(2))
    assert len(epochs) == 2
    assert reader.stats.bad_sentences == 1


def test_garbage_without_a_dollar_is_never_buffered() -> None:
    reader = NmeaReader()
    for _ in range(100):
        reader.feed(b"x" * 10_000, 0.0)
    assert reader.buffered_bytes == 0
    assert reader.stats.garbage_bytes == 1_000_000


@pytest.mark.parametrize("chars, kept", [(120, True), (121, False)])
def test_lines_up_to_120_characters_are_kept(chars: int, kept: bool) -> None:
    body = "GPTXT,01,01,02," + "a" * (chars - 4 - 15)  # '$' and '*hh' make 4
    line = with_checksum(body)
    assert len(line.rstrip()) == chars
    reader = NmeaReader()
    _feed_all(reader, line.encode())
    assert reader.stats.sentences == ({"TXT": 1} if kept else {})
    assert reader.stats.overlong == (0 if kept else 1)


# --- epochs: merge and completion ---------------------------------------------------------------


def test_sentences_of_one_utc_time_merge_into_one_epoch() -> None:
    t = START + timedelta(seconds=0.3)
    data = (format_rmc(t, 48.5, -3.25, 12.0, 270.0) + format_vtg(12.5, 271.0)
            + format_gga(t, 48.5, -3.25, satellites=11, hdop=0.7, altitude_m=123.4)
            + format_rmc(t + timedelta(seconds=0.1), 48.5, -3.25, 12.0, 270.0))
    epoch, nxt = _feed_all(NmeaReader(), data.encode())
    assert epoch.utc_time_s == pytest.approx(43200.3)
    assert epoch.utc_date == date(2024, 5, 1)
    assert epoch.valid
    assert (epoch.lat_deg, epoch.lon_deg) == pytest.approx((48.5, -3.25))
    assert epoch.speed_mps == pytest.approx(12.0, abs=1e-3)  # RMC's, not VTG's
    assert epoch.course_deg == pytest.approx(270.0)
    assert (epoch.satellites, epoch.hdop, epoch.fix_quality) == (11, 0.7, 1)
    assert epoch.altitude_m == pytest.approx(123.4)
    assert epoch.sentence_types == ("RMC", "VTG", "GGA")
    assert epoch.raw_lines == tuple(data.splitlines()[:3])
    assert nxt.sentence_types == ("RMC",)


def test_vtg_alone_gives_the_speed_and_times_with_other_decimals_still_merge() -> None:
    t = START
    gga = format_gga(t, LAT, LON).replace("120000.00", "120000.000")
    gga = with_checksum(gga[1:gga.index("*")])
    data = format_vtg(20.0, 45.0) + gga + format_gga(t + timedelta(seconds=1), LAT, LON)
    epoch, _ = _feed_all(NmeaReader(), data.encode())
    assert epoch.sentence_types == ("VTG", "GGA")
    assert epoch.speed_mps == pytest.approx(20.0, abs=1e-3)
    assert epoch.course_deg == pytest.approx(45.0)


def test_before_learning_an_epoch_ends_with_the_next_utc_time() -> None:
    reader = NmeaReader()
    lines = _lines(_stream(2))
    returned = [reader.feed(line, 0.01 * i) for i, line in enumerate(lines)]
    assert [len(r) for r in returned] == [0, 0, 0, 0, 1, 0, 0, 0]
    assert returned[4][0].utc_time_s == pytest.approx(43200.0)
    assert returned[4][0].receive_s == pytest.approx(0.02)  # its GGA, not the RMC that ended it
    assert reader.learnt_types is None


def test_once_learnt_an_epoch_is_returned_by_the_feed_of_its_last_sentence() -> None:
    reader = NmeaReader()
    lines = _lines(_stream(8))  # RMC VTG GGA GSA per epoch
    returned = [reader.feed(line, 0.001 * i) for i, line in enumerate(lines)]
    assert reader.learnt_types == {"RMC", "VTG", "GGA"}
    for epoch_no in range(3, 8):
        gga_index = 4 * epoch_no + 2
        (epoch,) = returned[gga_index]
        assert epoch.utc_time_s == pytest.approx(43200.0 + epoch_no / 10)
        assert epoch.receive_s == pytest.approx(0.001 * gga_index)
    assert sum(len(r) for r in returned) == 8
    assert reader.flush(math.inf) == []


def test_a_missing_sentence_completes_at_the_next_utc_time_then_low_latency_resumes() -> None:
    lines = _lines(_stream(8))
    del lines[4 * 5 + 2]  # epoch 5's GGA is lost
    reader = NmeaReader()
    returned = [reader.feed(line, 0.0) for line in lines]
    (epoch5,) = returned[4 * 6 - 1]  # completed by epoch 6's RMC
    assert epoch5.sentence_types == ("RMC", "VTG")
    assert len(returned[4 * 6 + 1]) == 1  # epoch 6 again at its GGA
    assert reader.stats.epochs == 8


def test_flush_completes_a_pending_epoch_only_after_the_timeout() -> None:
    reader = NmeaReader(NmeaConfig(epoch_timeout_s=0.15))
    data = _stream(1)
    assert reader.feed(data, 10.0) == []
    assert reader.flush(10.1) == []
    (epoch,) = reader.flush(10.2)
    assert epoch.receive_s == 10.0
    assert reader.flush(99.0) == []


def test_a_pending_epoch_expires_on_the_next_line_without_flush() -> None:
    reader = NmeaReader(NmeaConfig(epoch_timeout_s=0.15))
    assert reader.feed(format_gga(START, LAT, LON).encode(), 10.0) == []
    (epoch,) = reader.feed(with_checksum("GPTXT,01,01,02,late").encode(), 10.5)
    assert epoch.sentence_types == ("GGA",)
    assert reader.feed(format_rmc(START, LAT, LON, 1.0, 0.0).encode(), 10.6) == []
    assert reader.stats.late_sentences == 1


def test_a_slow_link_that_keeps_talking_is_not_cut_by_the_timeout() -> None:
    """At 4800 baud a 1 Hz epoch spans most of the second; any sentence keeps it open."""
    t = START
    gsv = with_checksum("GPGSV,3,1,12,01,40,083,46,02,17,308,41,12,07,344,39,14,22,228,45")
    lines = [format_gga(t, LAT, LON), gsv, gsv, gsv, format_rmc(t, LAT, LON, 1.0, 0.0),
             format_gga(t + timedelta(seconds=1), LAT, LON)]
    reader = NmeaReader()
    out = []
    for i, line in enumerate(lines):
        out += reader.flush(0.12 * i) + reader.feed(line.encode(), 0.12 * i)
    assert out[0].sentence_types == ("GGA", "RMC")
    assert reader.stats.late_sentences == 0


def test_a_sentence_after_its_epoch_was_emitted_is_late_and_dropped() -> None:
    lines = _lines(_stream(5))
    rmc4 = lines[16]
    reader = NmeaReader()
    epochs = [e for line in lines for e in reader.feed(line, 0.0)]
    assert epochs[-1].utc_time_s == pytest.approx(43200.4)
    assert reader.feed(rmc4, 0.0) == []
    assert reader.stats.late_sentences == 1
    assert reader.stats.epochs == 5


def test_the_learnt_set_follows_a_receiver_that_stops_sending_vtg() -> None:
    data = _stream(5) + b"".join(_epoch_text(i, vtg=False).encode() for i in range(5, 12))
    lines = _lines(data)
    reader = NmeaReader()
    returned = [reader.feed(line, 0.0) for line in lines]
    assert reader.learnt_types == {"RMC", "GGA"}
    last_gga = len(lines) - 2
    assert [e.utc_time_s for e in returned[last_gga]] == pytest.approx([43201.1])


def test_a_receiver_stuck_on_one_utc_time_does_not_grow_an_epoch() -> None:
    gga = format_gga(START, LAT, LON).encode()
    reader = NmeaReader()
    epochs = _feed_all(reader, gga * 1000)
    assert len(epochs) == 1
    assert len(epochs[0].raw_lines) <= 16
    assert reader.stats.late_sentences == 1000 - len(epochs[0].raw_lines)


def test_cold_start_sentences_without_time_emit_no_epoch() -> None:
    cold = (with_checksum("GPRMC,,V,,,,,,,,,,N") + with_checksum("GPVTG,,,,,,,,,N")
            + with_checksum("GPGGA,,,,,,0,00,99.99,,,,,,")) * 3
    reader = NmeaReader()
    assert _feed_all(reader, cold.encode()) == []
    assert reader.stats.untimed_epochs == 3
    assert reader.stats.sentences == {"RMC": 3, "VTG": 3, "GGA": 3}
    assert reader.stats.bad_sentences == 0


# --- validity -------------------------------------------------------------------------------------


def _single_epoch(*sentences: str) -> GpsEpoch:
    (epoch,) = _feed_all(NmeaReader(), "".join(sentences).encode())
    return epoch


def test_gst_gives_the_fix_the_receivers_own_sigma_of_latitude_and_longitude() -> None:
    epoch = _single_epoch(format_gga(START, LAT, LON, quality=4),
                          format_gst(START, 0.021, 0.017, 0.05))
    assert (epoch.fix_quality, epoch.lat_sigma_m, epoch.lon_sigma_m) == (4, 0.021, 0.017)
    assert epoch.sentence_types == ("GGA", "GST")
    assert _single_epoch(format_gga(START, LAT, LON)).lat_sigma_m is None


@pytest.mark.parametrize("body, kind", [
    ("GPGST,120000.00,0.02,0.02,0.01,0.0,-0.02,0.01,0.05", "out_of_range"),
    ("GPGST,120000.00,0.02,0.02,0.01,0.0,abc,0.01,0.05", "parse_error"),
    ("GPGST,120000.00,0.02,0.02,0.01,0.0,0.02", "parse_error"),
])
def test_a_bad_gst_is_counted_and_the_fix_keeps_no_sigma(body: str, kind: str) -> None:
    reader = NmeaReader()
    (epoch,) = _feed_all(reader, (format_gga(START, LAT, LON) + with_checksum(body)).encode())
    assert reader.stats.bad_by_kind[kind] == 1
    assert epoch.valid and epoch.lat_sigma_m is None


def test_a_receiver_without_a_fix_gives_invalid_epochs() -> None:
    epochs = _feed_all(NmeaReader(), _stream(4, fix=False))
    assert len(epochs) == 4
    assert not any(e.valid for e in epochs)
    assert all(e.lat_deg is None and e.lon_deg is None and e.speed_mps is None for e in epochs)
    assert all(e.fix_quality == 0 for e in epochs)


def test_a_position_with_status_v_is_not_a_fix() -> None:
    epoch = _single_epoch(format_rmc(START, LAT, LON, 5.0, 10.0, fix_valid=False))
    assert not epoch.valid
    assert epoch.lat_deg is None


def test_one_source_saying_no_fix_makes_the_epoch_invalid() -> None:
    epoch = _single_epoch(format_rmc(START, LAT, LON, 5.0, 10.0),
                          format_gga(START, LAT, LON, fix_valid=False))
    assert not epoch.valid


@pytest.mark.parametrize("quality, valid", [(1, True), (2, True), (4, True), (5, True),
                                            (0, False), (6, False), (7, False), (8, False)])
def test_gga_quality_1_to_5_is_a_fix_dead_reckoning_manual_and_simulation_are_not(
        quality: int, valid: bool) -> None:
    gga = format_gga(START, LAT, LON)
    body = gga[1:gga.index("*")].split(",")
    body[6] = str(quality)
    epoch = _single_epoch(with_checksum(",".join(body)))
    assert epoch.valid is valid
    assert epoch.fix_quality == quality


def test_gns_alone_gives_a_fix_from_its_mode_indicators() -> None:
    gns = with_checksum("GNGNS,120000.00,4807.038000,N,01131.000000,E,AAN,14,0.8,519.3,47.0,,,V")
    epoch = _single_epoch(gns)
    assert epoch.valid
    assert epoch.gns_mode == "AAN"
    assert (epoch.satellites, epoch.hdop) == (14, 0.8)
    assert epoch.lat_deg == pytest.approx(48.1173)
    no_fix = _single_epoch(with_checksum("GNGNS,120000.00,,,,,NNN,00,99.9,,,,,V"))
    assert not no_fix.valid


# --- bad input by kind ----------------------------------------------------------------------------


def _set_field(line: str, index: int, value: str) -> str:
    body = line[1:line.index("*")].split(",")
    body[index] = value
    return with_checksum(",".join(body))


RMC1 = format_rmc(START + timedelta(seconds=1), LAT, LON, 10.0, 0.0)
GGA1 = format_gga(START + timedelta(seconds=1), LAT, LON)
BAD_LINES: dict[str, list[str]] = {
    "checksum_error": [RMC1[:-4] + ("00" if RMC1[-4:-2] != "00" else "11") + "\r\n"],
    "no_checksum": [RMC1.split("*")[0] + "\r\n"],
    "truncated": [RMC1[:30], "$GPRMC,120001.00,A,48\x00\r\n"],  # cut by the next '$', by binary
    "parse_error": [
        _set_field(RMC1, 7, "1O.5"),  # letter O in the speed
        _set_field(GGA1, 7, "x9"),  # satellites
        _set_field(RMC1, 1, "12a001.00"),  # time
        _set_field(RMC1, 2, "X"),  # status
        _set_field(RMC1, 4, "Q"),  # hemisphere
        with_checksum("GPRMC,120001.00,A,4807.038,N"),  # too few fields
        with_checksum("GPGGA" + ",1" * 20),  # too many fields
        "$GPGGA,120001.00,,,,,0,00,,,,,,,*ZZ\r\n",  # checksum not hex
        with_checksum("PUBX"),  # pynmea2 fails on a proprietary sentence without fields
    ],
    "unknown_type": [with_checksum("GPXYZ,1,2,3")],
    "out_of_range": [
        _set_field(RMC1, 3, "9512.000"),  # latitude 95 degrees
        _set_field(RMC1, 5, "18130.000"),  # longitude 181 degrees
        _set_field(RMC1, 3, "4861.000"),  # 61 minutes
        _set_field(RMC1, 7, "999.0"),  # 514 m/s
        _set_field(RMC1, 7, "nan"),
        _set_field(GGA1, 8, "inf"),  # HDOP
        _set_field(GGA1, 9, "200000.0"),  # altitude 200 km
        _set_field(RMC1, 8, "361.0"),  # course
        _set_field(RMC1, 1, "250001.00"),  # 25 o'clock
        _set_field(RMC1, 9, "320524"),  # 32 May
        _set_field(_set_field(RMC1, 3, ""), 4, ""),  # status A without latitude
        _set_field(_set_field(GGA1, 2, ""), 3, ""),  # quality 1 without latitude
        _set_field(GGA1, 6, "9"),  # quality
    ],
    "overlong": ["$GPGGA," + "1," * 70 + "*00\r\n"],
}


def test_every_bad_kind_has_a_case() -> None:
    assert set(BAD_LINES) == set(BAD_KINDS)


@pytest.mark.parametrize("kind, line", [(k, line) for k, lines in BAD_LINES.items() for line in lines])
def test_a_bad_sentence_is_counted_by_kind_and_the_good_ones_around_it_still_parse(
        kind: str, line: str) -> None:
    before = _stream(3)
    after = _stream(6)[len(before):]
    reader = NmeaReader()
    epochs = _feed_all(reader, before + line.encode("latin-1") + after)
    assert reader.stats.bad_by_kind == {k: int(k == kind) for k in BAD_KINDS}
    assert reader.stats.bad_sentences == 1
    assert kind in reader.stats.examples
    assert len(epochs) == 6
    assert all(e.valid and e.sentence_types == ("RMC", "VTG", "GGA") for e in epochs)


def test_without_require_checksum_a_bare_sentence_is_accepted() -> None:
    reader = NmeaReader(NmeaConfig(require_checksum=False))
    epochs = _feed_all(reader, (RMC1.split("*")[0] + "\r\n").encode())
    assert len(epochs) == 1 and epochs[0].valid
    assert reader.stats.bad_sentences == 0


def test_proprietary_and_other_types_are_counted_never_errors() -> None:
    others = [with_checksum(b) for b in (
        "PUBX,00,120000.00,4807.038,N,01131.000,E,519.3,G3,2.1,2.0,0.007,77.52,0.007,,0.92,1.19,0.77,9,0,0",
        "PSRF150,1", "PGRME,15.0,M,45.0,M,25.0,M", "GPGSV,1,1,01,01,40,083,46",
        "GNGSA,A,3,01,,,,,,,,,,,,1.0,0.8,0.6",
        "GPGLL,4807.038,N,01131.000,E,120000.00,A,A", "GPZDA,120000.00,01,05,2024,00,00",
        "GPTXT,01,01,02,ANTSTATUS=OK", "IIGGA,120000.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")]
    reader = NmeaReader()
    epochs = _feed_all(reader, "".join(others).encode() + _stream(3))
    assert reader.stats.sentences == {"PUBX": 1, "PSRF": 1, "PGRM": 1, "GSV": 1, "GSA": 4, "GLL": 1,
                                      "ZDA": 1, "TXT": 1, "GGA": 4, "RMC": 3, "VTG": 3}
    assert reader.stats.bad_sentences == 0
    assert len(epochs) == 3  # the IIGGA (not a GNSS talker) made none


@pytest.mark.parametrize("talker", ["GP", "GN", "GL", "GA", "BD", "GB", "QZ"])
def test_every_gnss_talker_is_used(talker: str) -> None:
    epochs = _feed_all(NmeaReader(), _stream(2, talker=talker))  # type: ignore[arg-type]
    assert [e.valid for e in epochs] == [True, True]


def test_the_dirty_fixture_counts_every_kind_and_keeps_every_good_epoch() -> None:
    reader = NmeaReader()
    epochs = _feed_all(reader, (DATA / "dirty.nmea").read_bytes())
    assert reader.stats.bad_by_kind == {"checksum_error": 1, "no_checksum": 1, "truncated": 2,
                                        "parse_error": 3, "unknown_type": 1, "out_of_range": 4,
                                        "overlong": 1}
    assert reader.stats.garbage_bytes == 50
    assert reader.stats.sentences == {"RMC": 9, "GGA": 18, "PGRM": 1}
    assert [e.utc_time_s for e in epochs] == pytest.approx([28800.0 + s for s in range(19)])
    assert [e.utc_time_s - 28800 for e in epochs if not e.valid] == [13, 14]


# --- formatting -----------------------------------------------------------------------------------


@pytest.mark.parametrize("decimals", [6, 7])
def test_format_then_parse_round_trips_to_under_a_centimetre(decimals: int) -> None:
    rng = random.Random(3)
    points = [(rng.uniform(-89.9, 89.9), rng.uniform(-179.9, 179.9)) for _ in range(300)]
    points += [(0.0, 0.0), (-0.0000001, -0.0000001), (47.9999999999, -7.9999999999), (89.99999, 179.99999),
               (-33.8688197, 151.2092955), (37.3874583, -121.9723603)]
    worst = 0.0
    for lat, lon in points:
        epoch = _single_epoch(format_rmc(START, lat, lon, 3.0, 12.5, minute_decimals=decimals),
                              format_gga(START, lat, lon, minute_decimals=decimals))
        assert epoch.lat_deg is not None and epoch.lon_deg is not None
        worst = max(worst, _distance_m(lat, lon, epoch.lat_deg, epoch.lon_deg))
    assert worst < 0.01


def test_format_round_trips_time_date_speed_and_course() -> None:
    t = datetime(2024, 12, 31, 23, 59, 59, 996_000, tzinfo=UTC)  # rounds into the next year
    epoch = _single_epoch(format_rmc(t, LAT, LON, 33.3333, 359.99))
    assert epoch.utc_time_s == 0.0
    assert epoch.utc_date == date(2025, 1, 1)
    assert epoch.speed_mps == pytest.approx(33.3333, abs=0.5 * 0.001 * KNOT_MPS)
    assert epoch.course_deg == pytest.approx(359.99)


def test_with_checksum_matches_a_known_sentence() -> None:
    assert with_checksum("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,") == (
        "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n")


@pytest.mark.parametrize("make", [
    lambda: with_checksum("$GPGGA,1"), lambda: with_checksum("GPGGA,1*00"), lambda: with_checksum("GP\r\n"),
    lambda: format_gga(START, 90.5, 0.0), lambda: format_gga(START, 0.0, -180.5),
    lambda: format_gga(START, math.nan, 0.0), lambda: format_rmc(START, 0.0, 0.0, -1.0, 0.0),
    lambda: format_rmc(START, 0.0, 0.0, 1.0, 0.0, talker="gp"),
    lambda: format_gga(START, 0.0, 0.0, satellites=100),
    lambda: format_gga(START, 0.0, 0.0, minute_decimals=9),
])
def test_format_helpers_refuse_what_they_cannot_write(make: Callable[[], str]) -> None:
    with pytest.raises(ValueError):
        make()


def test_aware_datetimes_in_other_zones_are_written_in_utc() -> None:
    t = datetime(2024, 5, 1, 14, 0, 0, tzinfo=timezone(timedelta(hours=2)))
    assert format_gga(t, LAT, LON).startswith("$GPGGA,120000.00,")


# --- rate -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("rate_hz", [1, 5, 10, 20])
def test_rate_is_detected_from_the_utc_times(rate_hz: int) -> None:
    reader = NmeaReader()
    _feed_all(reader, _stream(30, rate_hz))
    assert reader.rate_hz == pytest.approx(rate_hz)


def test_rate_survives_gaps_and_midnight() -> None:
    reader = NmeaReader()
    start = datetime(2024, 5, 1, 23, 59, 59, tzinfo=UTC)
    times = [start + timedelta(seconds=0.2 * i) for i in range(20) if i not in (7, 8, 9)]
    _feed_all(reader, "".join(format_gga(t, LAT, LON) for t in times).encode())
    assert reader.rate_hz == pytest.approx(5.0)


def test_rate_is_known_from_two_epochs_across_midnight() -> None:
    reader = NmeaReader()
    before = datetime(2024, 5, 1, 23, 59, 59, 900_000, tzinfo=UTC)
    _feed_all(reader, (format_gga(before, LAT, LON) + format_gga(before + timedelta(seconds=0.1), LAT, LON))
              .encode())
    assert reader.rate_hz == pytest.approx(10.0)


def test_gaps_are_intervals_longer_than_one_and_a_half_periods_also_across_midnight() -> None:
    times = [86399.6, 86399.8, 0.0, 0.2, 0.6, 0.8, 1.1]  # 0.3 s (1.5 periods) is no gap yet
    epochs = [GpsEpoch(t, None, False, None, None, None, None, None, None, None, ("GGA",), 0.0, ())
              for t in times]
    assert gps_check.find_gaps(epochs, 5.0) == [(0.2, 0.6)]
    assert gps_check.find_gaps(epochs, None) == []


def test_rate_is_unknown_before_two_epochs() -> None:
    reader = NmeaReader()
    _feed_all(reader, _stream(1))
    assert reader.rate_hz is None


# --- gps-check ------------------------------------------------------------------------------------


def _gps_check(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(["gps-check", *argv])
    out, err = capsys.readouterr()
    return code, out, err


REQUIRED_KEYS = ("epochs", "valid_fixes", "sentences", "checksum_errors", "bad_sentences", "gaps", "rate_hz")
EXPECTED_JSON = {
    "ublox_10hz.nmea": {"epochs": 38, "valid_fixes": 35, "checksum_errors": 0, "bad_sentences": 0,
                        "gaps": 1, "rate_hz": 10.0,
                        "sentences": {"GGA": 38, "GLL": 38, "GSA": 73, "GSV": 178, "PUBX": 8,
                                      "RMC": 38, "TXT": 4, "VTG": 38}},
    "sirf_1hz.nmea": {"epochs": 12, "valid_fixes": 10, "checksum_errors": 0, "bad_sentences": 0,
                      "gaps": 0, "rate_hz": 1.0,
                      "sentences": {"GGA": 12, "GSA": 12, "GSV": 9, "PSRF": 3, "RMC": 12}},
    "dirty.nmea": {"epochs": 19, "valid_fixes": 17, "checksum_errors": 1, "bad_sentences": 13,
                   "gaps": 0, "rate_hz": 1.0, "sentences": {"GGA": 18, "PGRM": 1, "RMC": 9}},
}


@pytest.mark.parametrize("name", FIXTURES)
def test_gps_check_json_on_the_fixtures(capsys: pytest.CaptureFixture[str], name: str) -> None:
    code, out, _ = _gps_check(capsys, str(DATA / name), "--json")
    report = json.loads(out)
    assert code == 0
    assert list(report)[:len(REQUIRED_KEYS)] == list(REQUIRED_KEYS)
    assert {k: report[k] for k in REQUIRED_KEYS} == EXPECTED_JSON[name]


def test_gps_check_text_names_the_gap(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _gps_check(capsys, str(DATA / "ublox_10hz.nmea"), "--list")
    assert code == 0
    assert "09:30:02.400 -> 09:30:02.700 (0.30 s)" in out
    assert "epochs: 38, valid fixes: 35" in out
    assert out.count("no fix") == 3


def test_gps_check_without_any_nmea_exits_65(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = tmp_path / "noise.bin"
    path.write_bytes(bytes(range(256)) * 8 + b"$GPGGA,1,2*00\r\n")
    code, out, err = _gps_check(capsys, str(path), "--json")
    assert code == EX_DATAERR
    assert json.loads(out)["epochs"] == 0
    assert str(path) in err


def test_gps_check_on_a_missing_path_exits_66_naming_it(capsys: pytest.CaptureFixture[str],
                                                       tmp_path: Path) -> None:
    missing = tmp_path / "no-such-capture.nmea"
    code, out, err = _gps_check(capsys, str(missing))
    assert code == EX_NOINPUT
    assert out == ""
    assert str(missing) in err


def test_gps_check_on_a_directory_exits_66(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = _gps_check(capsys, str(tmp_path))
    assert code == EX_NOINPUT
    assert str(tmp_path) in err


@pytest.mark.skipif(not os.path.exists("/dev/null"), reason="needs /dev/null")
def test_gps_check_on_a_character_device_that_is_no_serial_port_exits_69(
        capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _gps_check(capsys, "/dev/null", "--seconds", "0.1")
    assert code == EX_UNAVAILABLE
    assert "serial port /dev/null" in err


class _FakePort:
    """Hands out one prepared chunk per read; each read advances the fake clock by 1/64 s."""

    def __init__(self, chunks: list[bytes], clock: list[float]) -> None:
        self.chunks = chunks
        self._clock = clock

    @property
    def in_waiting(self) -> int:
        return len(self.chunks[0]) if self.chunks else 0

    def read(self, size: int = 1) -> bytes:
        self._clock[0] += 1 / 64
        return self.chunks.pop(0) if self.chunks else b""

    def close(self) -> None:
        self.chunks.clear()


def test_reading_a_port_feeds_with_the_clock_and_stops_at_the_deadline() -> None:
    now = [100.0]
    port = _FakePort(_lines(_stream(20)), now)  # 4 lines per epoch
    epochs = gps_check.read_link(port, NmeaReader(), 0.5, clock=lambda: now[0])
    assert now[0] == 100.5
    assert len(port.chunks) == 80 - 32
    assert len(epochs) == 8
    assert epochs[3].receive_s == 100.0 + 15 / 64  # epoch 3's GGA is the 15th chunk


def test_read_link_reads_a_pty_through_the_daemons_serial_link() -> None:
    from gpsguard.runtime.gps_source import SerialLink

    master, slave = os.openpty()
    try:
        port = SerialLink(os.ttyname(slave), 9600)
        try:
            data = _stream(3).replace(b"\r\n", b"\r")
            os.write(master, data)
            now = [0.0]

            def clock() -> float:
                now[0] += 0.05
                return now[0]

            reader = NmeaReader()
            epochs = gps_check.read_link(port, reader, 0.5, clock=clock)
        finally:
            port.close()
    finally:
        os.close(master)
        os.close(slave)
    assert [e.utc_time_s for e in epochs] == pytest.approx([43200.0, 43200.1, 43200.2])
    assert reader.stats.bad_sentences == 0


# --- fixtures ------------------------------------------------------------------------------------


def _fixture_script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("make_nmea_fixtures", DATA / "make_nmea_fixtures.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", FIXTURES)
def test_fixtures_are_what_the_script_writes_and_small(name: str) -> None:
    script = _fixture_script()
    data = (DATA / name).read_bytes()
    assert script.FIXTURES[name]() == data
    assert len(data) < 50_000


def test_fixture_line_endings_are_as_documented() -> None:
    ublox = (DATA / "ublox_10hz.nmea").read_bytes()
    sirf = (DATA / "sirf_1hz.nmea").read_bytes()
    assert ublox.count(b"\r\n") == ublox.count(b"\n") == ublox.count(b"\r") > 0
    assert sirf.count(b"\n") == 0 and sirf.count(b"\r") > 0
