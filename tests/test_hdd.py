"""HDD CSV reader and writer: round trips, the lat/lng quirk, and one error per kind of bad file."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from gpsguard.errors import NoInputError
from gpsguard_tools.drive import Drive
from gpsguard_tools.hdd import (
    LATLON_AMBIGUOUS,
    LATLON_HEADER,
    LATLON_QUIRK,
    HddFormatError,
    find_csv_dir,
    hdd_timestamps,
    list_sessions,
    read_drive,
    write_drive,
)

START_S = 1_491_846_065.116569281
EARTH_RADIUS_M = 6_371_008.8


def make_drive(
    *,
    lat0_deg: float = 37.39,
    lon0_deg: float = -122.05,
    heading_deg: float | None = None,
    duration_s: float = 60.0,
    speed_hz: float = 100.0,
    yaw_hz: float = 100.0,
    gps_hz: float = 100.0,
    seed: int = 7,
) -> Drive:
    """A smooth synthetic drive. ``heading_deg`` fixes a straight course; None means turning.

    Speed is 10 + 2 sin(0.1 t) m/s, so the distance driven is known in closed form.
    """
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi)

    def distance_m(t: np.ndarray) -> np.ndarray:
        return 10 * t - 20 * np.cos(0.1 * t + phase) + 20 * np.cos(phase)

    speed_t = np.arange(0, duration_s, 1 / speed_hz)
    yaw_t = np.arange(0, duration_s, 1 / yaw_hz)
    gps_t = np.arange(0, duration_s, 1 / gps_hz)
    speed_kmh = 3.6 * (10 + 2 * np.sin(0.1 * speed_t + phase))
    if heading_deg is None:
        yaw_rate_dps = 5 * np.sin(0.05 * yaw_t) + rng.normal(0, 0.1, yaw_t.size)
        heading = np.radians(5 / 0.05 * (1 - np.cos(0.05 * gps_t)))
    else:
        yaw_rate_dps = np.zeros(yaw_t.size)
        heading = np.full(gps_t.size, np.radians(heading_deg))
    # Step by step so a turning course still follows the distance driven.
    step_m = np.diff(distance_m(gps_t), prepend=0.0)
    north_m = np.cumsum(step_m * np.cos(heading))
    east_m = np.cumsum(step_m * np.sin(heading))
    lat = lat0_deg + np.degrees(north_m / EARTH_RADIUS_M)
    lon = lon0_deg + np.degrees(east_m / (EARTH_RADIUS_M * np.cos(np.radians(lat0_deg))))
    return Drive(
        name="synthetic",
        speed_t_s=START_S + speed_t,
        speed_kmh=speed_kmh,
        yaw_t_s=START_S + yaw_t,
        yaw_rate_dps_cw=yaw_rate_dps,
        gps_t_s=START_S + gps_t,
        lat_deg=lat,
        lon_deg=lon,
        metadata={},
    )


def lines_of(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines()


def set_lines(path: Path, lines: list[str]) -> None:
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def swap_position_columns(csv_dir: Path) -> None:
    """Rewrite rtk_pos.csv (2017 variant) with longitude first, as its header claims."""
    path = csv_dir / "rtk_pos.csv"
    header, *rows = lines_of(path)
    swapped = []
    for row in rows:
        stamp, unix, first, second = row.split(",")
        swapped.append(f"{stamp},{unix},{second},{first}")
    set_lines(path, [header, *swapped])


@pytest.fixture
def session(tmp_path: Path) -> Path:
    """A valid 2017-variant session of 10 s at 100 Hz."""
    write_drive(make_drive(duration_s=10.0), tmp_path / "201704101041")
    return tmp_path / "201704101041"


@pytest.mark.parametrize("variant", ["2017", "2018"])
def test_round_trip_keeps_values_within_printed_precision(tmp_path: Path, variant: str) -> None:
    drive = make_drive()
    drive.metadata = {"seed": 7, "sensor": {"speed_scale": 1.01}}
    csv_dir = write_drive(drive, tmp_path / "s1", variant=variant)
    back, report = read_drive(tmp_path / "s1")

    assert csv_dir == tmp_path / "s1" / "general" / "csv"
    assert back.name == "s1"
    assert back.metadata == drive.metadata
    assert report.variant == variant
    assert report.latlon_order == LATLON_QUIRK
    assert report.rows == {"vel.csv": 6000, "yaw.csv": 6000, "rtk_pos.csv": 6000}
    assert report.duplicates_dropped == {"vel.csv": 0, "yaw.csv": 0, "rtk_pos.csv": 0}
    # Unix times are printed to 1 ns, finer than a float64 holds near 1.5e9 s: exact.
    np.testing.assert_array_equal(back.speed_t_s, drive.speed_t_s)
    np.testing.assert_array_equal(back.yaw_t_s, drive.yaw_t_s)
    np.testing.assert_array_equal(back.gps_t_s, drive.gps_t_s)
    np.testing.assert_allclose(back.speed_kmh, drive.speed_kmh, rtol=0, atol=5e-7)
    np.testing.assert_allclose(back.yaw_rate_dps_cw, drive.yaw_rate_dps_cw, rtol=0, atol=5e-7)
    np.testing.assert_allclose(back.lat_deg, drive.lat_deg, rtol=0, atol=5e-10)
    np.testing.assert_allclose(back.lon_deg, drive.lon_deg, rtol=0, atol=5e-10)


@pytest.mark.parametrize(
    ("variant", "header", "fields"),
    [
        ("2017", "# timestamp,unix_timestamp,lng,lat", 4),
        ("2018", "# unix_timestamp,lng,lat", 3),
    ],
)
def test_writer_puts_latitude_first_under_the_lng_lat_header(
    tmp_path: Path, variant: str, header: str, fields: int
) -> None:
    drive = make_drive(duration_s=2.0)
    csv_dir = write_drive(drive, tmp_path / "s", variant=variant)
    lines = lines_of(csv_dir / "rtk_pos.csv")

    assert lines[0] == header
    first_row = lines[1].split(",")
    assert len(first_row) == fields
    assert first_row[-2] == f"{drive.lat_deg[0]:.9f}"
    assert first_row[-1] == f"{drive.lon_deg[0]:.9f}"


def test_writer_formats_columns_and_writes_utc_date_first(tmp_path: Path) -> None:
    drive = make_drive(duration_s=1.0)
    drive.speed_t_s = np.array([1_491_846_066.0, 1_491_846_066.5])
    drive.speed_kmh = np.array([12.3456789, 0.0])
    csv_dir = write_drive(drive, tmp_path / "s")
    lines = lines_of(csv_dir / "vel.csv")

    assert lines[0] == "# timestamp,unix_timestamp,speed"
    assert lines[1] == "20170410174106.000000000,1491846066.000000000,12.345679"
    assert lines[2] == "20170410174106.500000000,1491846066.500000000,0.000000"
    for line in lines_of(csv_dir / "yaw.csv")[1:]:
        stamp, unix, _ = line.split(",")
        utc = datetime.fromtimestamp(int(unix.split(".")[0]), UTC).strftime("%Y%m%d%H%M%S")
        assert stamp == f"{utc}.{unix.split('.')[1]}"
    assert lines_of(csv_dir / "yaw.csv")[1].split(",")[2] == f"{drive.yaw_rate_dps_cw[0]:.6f}"


def test_timestamps_are_utc_dates_and_carry_rounding_into_the_second() -> None:
    unix_s = np.array(
        [
            0.9999999999,  # rounds to 1 s: the nanoseconds must carry into the seconds
            datetime(2016, 2, 29, 23, 59, 59, tzinfo=UTC).timestamp() + 0.25,
            datetime(2017, 12, 31, 23, 59, 59, tzinfo=UTC).timestamp() + 0.999999,
        ]
    )
    stamps, unix = hdd_timestamps(unix_s)

    assert stamps == [
        "19700101000001.000000000",
        "20160229235959.250000000",
        "20171231235959.999999046",
    ]
    assert unix == ["1.000000000", "1456790399.250000000", "1514764799.999999046"]


def test_writer_adds_rtk_track_with_course_from_consecutive_fixes(tmp_path: Path) -> None:
    drive = make_drive(heading_deg=90.0, duration_s=3.0, gps_hz=1.0)
    csv_dir = write_drive(drive, tmp_path / "s", variant="2018")
    lines = lines_of(csv_dir / "rtk_track.csv")

    assert lines[0] == "# unix_timestamp,GPS_course,GPS_Yaw(heading),GPS_Pitch,GPS_Roll"
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    assert rows.shape == (3, 5)
    np.testing.assert_allclose(rows[:, 1], 90.0, atol=1e-3)
    np.testing.assert_array_equal(rows[:, 2], rows[:, 1])
    np.testing.assert_array_equal(rows[:, 3:], 0.0)


def test_reads_longitude_first_when_the_data_shows_it(session: Path) -> None:
    original, _ = read_drive(session)
    swap_position_columns(find_csv_dir(session))
    drive, report = read_drive(session)

    assert report.latlon_order == LATLON_HEADER
    np.testing.assert_array_equal(drive.lat_deg, original.lat_deg)
    np.testing.assert_array_equal(drive.lon_deg, original.lon_deg)


@pytest.mark.parametrize(("lng_first", "expected"), [(False, LATLON_QUIRK), (True, LATLON_HEADER)])
def test_speed_distance_decides_order_when_both_columns_fit_a_latitude(
    tmp_path: Path, lng_first: bool, expected: str
) -> None:
    # Heading north at (10, 20): read the other way round the track is cos(20 deg) = 6 % shorter.
    drive = make_drive(lat0_deg=10.0, lon0_deg=20.0, heading_deg=0.0, gps_hz=1.0)
    csv_dir = write_drive(drive, tmp_path / "s")
    if lng_first:
        swap_position_columns(csv_dir)
    back, report = read_drive(csv_dir)

    assert report.latlon_order == expected
    np.testing.assert_allclose(back.lat_deg, drive.lat_deg, atol=5e-10)
    np.testing.assert_allclose(back.lon_deg, drive.lon_deg, atol=5e-10)


def test_order_is_ambiguous_when_both_readings_match_the_speed(tmp_path: Path) -> None:
    # Heading east at (10, 20) the two readings differ by only 1.5 %: too close to call.
    drive = make_drive(lat0_deg=10.0, lon0_deg=20.0, heading_deg=90.0, gps_hz=1.0)
    csv_dir = write_drive(drive, tmp_path / "s")
    swap_position_columns(csv_dir)
    back, report = read_drive(csv_dir)

    assert report.latlon_order == LATLON_AMBIGUOUS
    assert any("speed-integrated" in note for note in report.notes)
    np.testing.assert_allclose(back.lat_deg, drive.lon_deg, atol=5e-10)


def test_reads_50_hz_speed_and_1_hz_gps(tmp_path: Path) -> None:
    drive = make_drive(duration_s=30.0, speed_hz=50.0, gps_hz=1.0)
    write_drive(drive, tmp_path / "s")
    back, report = read_drive(tmp_path / "s")

    assert report.rows == {"vel.csv": 1500, "yaw.csv": 3000, "rtk_pos.csv": 30}
    np.testing.assert_array_equal(back.gps_t_s, drive.gps_t_s)
    np.testing.assert_allclose(back.speed_kmh, drive.speed_kmh, atol=5e-7)
    assert back.duration_s == pytest.approx(29.0)


def test_other_files_are_ignored(session: Path) -> None:
    csv_dir = find_csv_dir(session)
    (csv_dir / "steer.csv").write_text("# timestamp,unix_timestamp,steer\nnot,a,number\n")
    (csv_dir / "turn_signal.csv").write_bytes(b"")
    _, report = read_drive(session)

    assert set(report.rows) == {"vel.csv", "yaw.csv", "rtk_pos.csv"}
    assert "ignored: rtk_track.csv, steer.csv, turn_signal.csv" in report.notes


def test_bom_crlf_and_trailing_blank_lines_are_accepted(session: Path) -> None:
    original, _ = read_drive(session)
    path = find_csv_dir(session) / "yaw.csv"
    path.write_bytes(b"\xef\xbb\xbf" + "\r\n".join(lines_of(path)).encode() + b"\r\n\r\n\n")
    drive, report = read_drive(session)

    assert report.rows["yaw.csv"] == original.yaw_t_s.size
    np.testing.assert_array_equal(drive.yaw_rate_dps_cw, original.yaw_rate_dps_cw)


def test_exact_duplicate_rows_are_dropped_and_counted(session: Path) -> None:
    original, _ = read_drive(session)
    path = find_csv_dir(session) / "vel.csv"
    lines = lines_of(path)
    set_lines(path, lines[:5] + [lines[4], lines[4]] + lines[5:] + [lines[-1]])
    drive, report = read_drive(session)

    assert report.duplicates_dropped["vel.csv"] == 3
    assert report.rows["vel.csv"] == len(lines) - 1
    assert "vel.csv: dropped 3 exact duplicate row(s)" in report.notes
    np.testing.assert_array_equal(drive.speed_t_s, original.speed_t_s)
    np.testing.assert_array_equal(drive.speed_kmh, original.speed_kmh)


def test_fixes_stay_in_file_order_with_their_repeats_for_placing(session: Path) -> None:
    """A logger's repeated or out-of-order fix is not the reader's to judge: the epoch
    placement drops and counts it (core.placement), so the reader keeps rtk_pos.csv as is."""
    original, _ = read_drive(session)
    path = find_csv_dir(session) / "rtk_pos.csv"
    lines = lines_of(path)
    set_lines(path, lines[:40] + [lines[38], lines[39]] + lines[40:])
    drive, report = read_drive(session)

    assert report.duplicates_dropped["rtk_pos.csv"] == 0
    assert report.rows["rtk_pos.csv"] == len(lines) + 1
    np.testing.assert_array_equal(drive.gps_t_s[:39], original.gps_t_s[:39])
    np.testing.assert_array_equal(drive.gps_t_s[39:41], original.gps_t_s[37:39])
    np.testing.assert_array_equal(drive.gps_t_s[41:], original.gps_t_s[39:])


def assert_names(exc: pytest.ExceptionInfo[HddFormatError], path: Path, line: int) -> None:
    message = str(exc.value)
    assert str(path) in message
    assert f"line {line}:" in message
    assert exc.value.path == path
    assert exc.value.line == line


def test_missing_file_is_named(session: Path) -> None:
    path = find_csv_dir(session) / "yaw.csv"
    path.unlink()
    with pytest.raises(HddFormatError, match="required file is missing") as exc:
        read_drive(session)
    assert str(path) in str(exc.value)
    assert exc.value.line is None


def test_zero_byte_file_fails_at_line_1(session: Path) -> None:
    path = find_csv_dir(session) / "vel.csv"
    path.write_bytes(b"")
    with pytest.raises(HddFormatError, match="empty") as exc:
        read_drive(session)
    assert_names(exc, path, 1)


def test_header_only_file_fails_at_line_2(session: Path) -> None:
    path = find_csv_dir(session) / "rtk_pos.csv"
    set_lines(path, lines_of(path)[:1])
    with pytest.raises(HddFormatError, match="no data rows") as exc:
        read_drive(session)
    assert_names(exc, path, 2)


def test_wrong_header_fails_at_line_1(session: Path) -> None:
    path = find_csv_dir(session) / "yaw.csv"
    set_lines(path, ["# timestamp,unix_timestamp,yaw_rate", *lines_of(path)[1:]])
    with pytest.raises(HddFormatError, match="unexpected header") as exc:
        read_drive(session)
    assert_names(exc, path, 1)


def test_mixed_variants_fail(session: Path) -> None:
    path = find_csv_dir(session) / "yaw.csv"
    rows = [line.split(",", 1)[1] for line in lines_of(path)[1:]]
    set_lines(path, ["# unix_timestamp,yaw(degree/s)", *rows])
    with pytest.raises(HddFormatError, match="2018 header but vel.csv is 2017") as exc:
        read_drive(session)
    assert_names(exc, path, 1)


def break_line(path: Path, line: int, edit: str) -> None:
    """Break 1-based ``line`` of ``path`` in the way the keyword ``edit`` names."""
    lines = lines_of(path)
    fields = lines[line - 1].split(",")
    if edit == "nan":
        fields[-1] = "nan"
    elif edit == "inf":
        fields[-1] = "-inf"
    elif edit == "backwards":
        fields = lines[line - 3].split(",")
    elif edit == "conflict":
        fields = lines[line - 2].split(",")
        fields[-1] = "99.000000"
    elif edit == "short":
        fields = fields[:-1]
    elif edit == "text":
        fields[-1] = "fast"
    elif edit == "blank":
        fields = [""]
    else:
        raise AssertionError(f"unknown edit {edit!r}")
    lines[line - 1] = ",".join(fields)
    set_lines(path, lines)


@pytest.mark.parametrize(
    ("name", "edit", "line", "problem"),
    [
        ("vel.csv", "nan", 7, "speed is not finite"),
        ("yaw.csv", "inf", 120, r"yaw\(degree/s\) is not finite"),
        ("yaw.csv", "backwards", 40, "goes backwards"),
        ("vel.csv", "conflict", 9, "repeats line 8 with different values"),
        ("rtk_pos.csv", "short", 33, "expected 4 comma-separated fields"),
        ("yaw.csv", "text", 501, "is not a number: 'fast'"),
        ("vel.csv", "blank", 12, "empty line"),
    ],
)
def test_bad_rows_fail_naming_file_and_line(
    session: Path, name: str, edit: str, line: int, problem: str
) -> None:
    path = find_csv_dir(session) / name
    break_line(path, line, edit)
    with pytest.raises(HddFormatError, match=problem) as exc:
        read_drive(session)
    assert_names(exc, path, line)


def test_wrong_column_count_on_every_row_fails_at_line_2(session: Path) -> None:
    path = find_csv_dir(session) / "vel.csv"
    set_lines(path, [lines_of(path)[0]] + [line + ",0.0" for line in lines_of(path)[1:]])
    with pytest.raises(HddFormatError, match="found 4") as exc:
        read_drive(session)
    assert_names(exc, path, 2)


def test_position_outside_180_degrees_fails(session: Path) -> None:
    path = find_csv_dir(session) / "rtk_pos.csv"
    lines = lines_of(path)
    stamp, unix, lat, _ = lines[4].split(",")
    lines[4] = f"{stamp},{unix},{lat},-222.0"
    set_lines(path, lines)
    with pytest.raises(HddFormatError, match="outside") as exc:
        read_drive(session)
    assert_names(exc, path, 5)


def test_metadata_is_written_sorted_and_removed_when_empty(tmp_path: Path) -> None:
    drive = make_drive(duration_s=1.0)
    drive.metadata = {"z": 1, "a": [1, 2]}
    write_drive(drive, tmp_path / "s")
    metadata_path = tmp_path / "s" / "gpsguard_session.json"
    assert metadata_path.read_text() == json.dumps(drive.metadata, sort_keys=True, indent=2) + "\n"

    drive.metadata = {}
    write_drive(drive, tmp_path / "s")
    assert not metadata_path.exists()
    assert read_drive(tmp_path / "s")[0].metadata == {}


def test_invalid_metadata_fails_naming_file_and_line(session: Path) -> None:
    path = session / "gpsguard_session.json"
    path.write_text('{\n  "seed": 1,\n  oops\n}\n')
    with pytest.raises(HddFormatError, match="invalid JSON") as exc:
        read_drive(session)
    assert_names(exc, path, 3)


def test_writer_rejects_drives_it_could_not_read_back(tmp_path: Path) -> None:
    drive = make_drive(duration_s=1.0)
    with pytest.raises(ValueError, match="unknown HDD variant"):
        write_drive(drive, tmp_path / "s", variant="2019")
    drive.gps_t_s = drive.gps_t_s[::-1].copy()
    with pytest.raises(ValueError, match=r"Drive\.gps: times must be >= 0 and strictly increasing"):
        write_drive(drive, tmp_path / "s")
    drive = make_drive(duration_s=1.0)
    drive.speed_kmh = drive.speed_kmh[:-1]
    with pytest.raises(ValueError, match=r"Drive\.speed: value arrays do not match"):
        write_drive(drive, tmp_path / "s")
    assert not (tmp_path / "s").exists()


def test_find_csv_dir_accepts_session_general_or_csv(session: Path) -> None:
    csv_dir = session / "general" / "csv"
    assert find_csv_dir(session) == csv_dir
    assert find_csv_dir(session / "general") == csv_dir
    assert find_csv_dir(csv_dir) == csv_dir
    with pytest.raises(HddFormatError, match="not an HDD session"):
        find_csv_dir(session.parent)


def test_list_sessions_finds_sessions_sorted(tmp_path: Path) -> None:
    drive = make_drive(duration_s=1.0)
    for name in ["root/b", "root/a", "root/deeper/c", "other/d"]:
        write_drive(drive, tmp_path / name)
    (tmp_path / "root" / "not_a_session").mkdir()

    found = list_sessions([tmp_path / "root", str(tmp_path / "other" / "d"), tmp_path / "root"])
    assert found == [tmp_path / p for p in ["other/d", "root/a", "root/b", "root/deeper/c"]]
    with pytest.raises(HddFormatError, match="no HDD session"):
        list_sessions([tmp_path / "root" / "not_a_session"])
    with pytest.raises(NoInputError, match="no such folder"):
        list_sessions([tmp_path / "missing"])


def test_a_folder_of_links_to_sessions_is_listed_and_a_link_loop_ends(tmp_path: Path) -> None:
    drive = make_drive(duration_s=1.0)
    for name in ("store/a", "store/b"):
        write_drive(drive, tmp_path / name)
    picked = tmp_path / "picked"
    picked.mkdir()
    (picked / "a").symlink_to(tmp_path / "store" / "a")
    (picked / "b").symlink_to(tmp_path / "store" / "b")
    (picked / "a-again").symlink_to(tmp_path / "store" / "a")  # the same session twice
    (picked / "loop").symlink_to(picked)
    assert list_sessions([picked]) == [picked / "a", picked / "b"]


def test_a_bad_session_folder_is_one_line_and_exit_65_or_66_not_a_traceback(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from gpsguard.cli import EX_DATAERR, main
    from gpsguard.errors import EX_NOINPUT

    (tmp_path / "empty").mkdir()
    for argv, code in (
            (["calibrate", str(tmp_path / "empty"), "--out", str(tmp_path / "c.json")], EX_DATAERR),
            (["evaluate", str(tmp_path / "missing"), "--report-dir", str(tmp_path / "r")],
             EX_NOINPUT)):
        assert main(argv) == code
        err = capsys.readouterr().err
        assert err.startswith(f"gpsguard {argv[0]}: ") and err.count("\n") == 1, err
        assert "Traceback" not in err
