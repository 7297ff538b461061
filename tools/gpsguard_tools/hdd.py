"""Read and write sessions in the Honda Research Institute Driving Dataset (HDD) CSV format.

A session is a folder ``<session>/general/csv/`` holding ``vel.csv`` (speed, km/h), ``yaw.csv``
(yaw rate, deg/s, positive = clockwise), ``rtk_pos.csv`` (fixes; values latitude first despite a
``lng,lat`` header) and optionally ``rtk_track.csv``. See docs/hdd-format.md for the format and the
cleaning policy: anything malformed raises :class:`HddFormatError` naming the file and line.
"""

from __future__ import annotations

import io
import json
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gpsguard.core.geo import haversine_m
from gpsguard.errors import BadInputError, NoInputError
from gpsguard_tools.drive import F64, Drive

VARIANTS = ("2017", "2018")
LATLON_QUIRK = "lat,lng (release quirk)"
LATLON_HEADER = "lng,lat (as the header says)"
LATLON_AMBIGUOUS = "lat,lng (ambiguous; assumed release quirk)"
METADATA_FILE = "gpsguard_session.json"
# The two lat/lng readings must differ by more than this fraction of the speed-integrated
# distance before the data is allowed to overrule the release quirk.
LATLON_DECISION_MARGIN = 0.05
# Below this speed-integrated distance (m) the track-length comparison means nothing.
LATLON_MIN_DISTANCE_M = 50.0

# Value columns of each file, after the time column(s).
VALUE_COLUMNS: dict[str, tuple[str, ...]] = {
    "vel.csv": ("speed",),
    "yaw.csv": ("yaw(degree/s)",),
    "rtk_pos.csv": ("lng", "lat"),
    "rtk_track.csv": ("GPS_course", "GPS_Yaw(heading)", "GPS_Pitch", "GPS_Roll"),
}
REQUIRED_FILES = ("vel.csv", "yaw.csv", "rtk_pos.csv")
_NUMBER = re.compile(r"\s*[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?\s*")
_NON_FINITE = re.compile(r"\s*[+-]?(nan|inf|infinity)\s*", re.IGNORECASE)


class HddFormatError(BadInputError):
    """A session folder or CSV file that does not follow the HDD format.

    ``path`` is the offending file or folder; ``line`` is its 1-based line number, or None when
    the problem is not on a line (a missing file).
    """

    def __init__(self, message: str, *, path: Path | None = None, line: int | None = None):
        super().__init__(message)
        self.path = path
        self.line = line


def _error(path: Path, line: int | None, problem: str) -> HddFormatError:
    where = f"{path}, line {line}" if line is not None else str(path)
    return HddFormatError(f"{where}: {problem}", path=path, line=line)


@dataclass
class ReadReport:
    """What :func:`read_drive` found and cleaned in one session."""

    session_dir: Path
    variant: str
    latlon_order: str
    rows: dict[str, int] = field(default_factory=dict)
    duplicates_dropped: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def header_columns(name: str, variant: str) -> tuple[str, ...]:
    """Column names of file ``name`` in ``variant`` ("2017" has the extra first column)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown HDD variant {variant!r}; expected one of {VARIANTS}")
    times = ("timestamp", "unix_timestamp") if variant == "2017" else ("unix_timestamp",)
    return times + VALUE_COLUMNS[name]


def find_csv_dir(path: Path) -> Path:
    """The ``general/csv`` folder of a session, given the session, its general/ or its csv/."""
    path = Path(path)
    for candidate in (path / "general" / "csv", path / "csv", path):
        if candidate.name == "csv" and candidate.parent.name == "general" and candidate.is_dir():
            return candidate
    raise _error(path, None, "not an HDD session: no general/csv/ folder here")


def list_sessions(paths: Iterable[str | Path]) -> list[Path]:
    """Session folders named by ``paths``: each a session, or a folder searched for sessions.

    A folder is a session when it contains ``general/csv``; the search does not descend into a
    session. Symlinked folders are followed (a folder of links to sessions works; a loop is
    walked once). Returns sorted, de-duplicated paths; raises NoInputError (exit 66) for a path that is
    not a folder and HddFormatError (65) if no session is found.
    """
    found: set[Path] = set()
    given = [Path(p) for p in paths]
    for root in given:
        if not root.is_dir():
            raise NoInputError(f"{root}: no such folder")
        seen: set[str] = set()  # folders followed through symlinks: a loop is walked once
        for dirpath, dirnames, _ in os.walk(root, followlinks=True):
            real = os.path.realpath(dirpath)
            if real in seen or (Path(dirpath) / "general" / "csv").is_dir():
                if real not in seen:
                    found.add(Path(dirpath))
                dirnames.clear()
            else:
                dirnames.sort()
            seen.add(real)
    if not found:
        names = ", ".join(str(p) for p in given) or "(no paths given)"
        raise HddFormatError(f"no HDD session (a folder with general/csv/) under: {names}")
    return sorted(found)


def _decode(path: Path) -> str:
    if not path.is_file():
        raise _error(path, None, "required file is missing")
    data = path.read_bytes()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise _error(path, line, f"not UTF-8 text ({exc.reason})") from exc
    return text.replace("\r\n", "\n") if "\r" in text else text


def _header_variant(path: Path, header: str) -> str:
    names = tuple(c.strip().lower() for c in header.strip().lstrip("#").split(","))
    for variant in VARIANTS:
        if names == tuple(c.lower() for c in header_columns(path.name, variant)):
            return variant
    expected = " or ".join("'# " + ",".join(header_columns(path.name, v)) + "'" for v in VARIANTS)
    raise _error(path, 1, f"unexpected header {header.strip()!r}; expected {expected}")


def _find_bad_line(path: Path, body: str, columns: tuple[str, ...]) -> HddFormatError | None:
    """Slow scan of the data lines (line 2 on) for the first one that does not parse."""
    for line_no, line in enumerate(body.split("\n"), start=2):
        if not line.strip():
            return _error(path, line_no, "empty line inside the data")
        fields = line.split(",")
        if len(fields) != len(columns):
            return _error(
                path,
                line_no,
                f"expected {len(columns)} comma-separated fields ({','.join(columns)}), "
                f"found {len(fields)}",
            )
        for name, value in zip(columns, fields, strict=True):
            if _NON_FINITE.fullmatch(value):
                return _error(path, line_no, f"{name} is not finite: {value.strip()!r}")
            if not _NUMBER.fullmatch(value):
                return _error(path, line_no, f"{name} is not a number: {value.strip()!r}")
    return None


def _parse_table(path: Path, text: str) -> tuple[str, F64]:
    """Header variant and the data rows of one file, as floats; every row checked."""
    if not text.strip():
        raise _error(path, 1, "file is empty; expected a '# ...' header line")
    header, _, body = text.partition("\n")
    variant = _header_variant(path, header)
    columns = header_columns(path.name, variant)
    body = body.rstrip()
    if not body:
        raise _error(path, 2, "no data rows after the header")
    try:
        table = np.loadtxt(
            io.StringIO(body), delimiter=",", comments=None, dtype=np.float64, ndmin=2
        )
    except ValueError as exc:
        bad = _find_bad_line(path, body, columns)
        raise bad or _error(path, None, f"unparseable data: {exc}") from exc
    if table.shape[1] != len(columns) or table.shape[0] != body.count("\n") + 1:
        # Skipped blank lines or a consistently wrong column count.
        raise _find_bad_line(path, body, columns) or _error(path, None, "unparseable data")
    finite = np.isfinite(table)
    if not finite.all():
        row, col = np.argwhere(~finite)[0]
        raise _error(path, int(row) + 2, f"{columns[col]} is not finite: {table[row, col]}")
    return variant, table


def _drop_exact_duplicates(path: Path, table: F64, time_col: int) -> tuple[F64, int]:
    """Rows with times sorted; exact duplicate rows dropped; returns the rows and the count."""
    step = np.diff(table[:, time_col])
    backwards = np.flatnonzero(step < 0)
    if backwards.size:
        i = int(backwards[0])
        raise _error(
            path,
            i + 3,
            f"unix_timestamp {table[i + 1, time_col]:.9f} goes backwards "
            f"(line {i + 2} has {table[i, time_col]:.9f})",
        )
    repeated = np.flatnonzero(step == 0)
    same_values = np.all(table[repeated + 1] == table[repeated], axis=1)
    if not same_values.all():
        i = int(repeated[~same_values][0])
        raise _error(
            path,
            i + 3,
            f"unix_timestamp {table[i, time_col]:.9f} repeats line {i + 2} with different values",
        )
    keep = np.ones(len(table), dtype=bool)
    keep[repeated + 1] = False
    return table[keep], int(repeated.size)


def _check_degrees(path: Path, position: F64) -> None:
    """Positions must be within +-180 degrees, whichever column is the latitude."""
    outside = np.flatnonzero(np.any(np.abs(position) > 180.0, axis=1))
    if outside.size:
        row = int(outside[0])
        raise _error(path, row + 2, f"position {position[row].tolist()} is outside +-180 deg")


def _read_table(csv_dir: Path, name: str, report: ReadReport) -> tuple[str, F64, F64]:
    """Variant, unix times (s) and value columns of one file; records rows in ``report``."""
    path = csv_dir / name
    variant, table = _parse_table(path, _decode(path))
    time_col = 1 if variant == "2017" else 0
    if name == "rtk_pos.csv":
        _check_degrees(path, table[:, time_col + 1 :])
        # fixes stay in file order, as a receiver delivered them: placing them on their epochs
        # drops a repeated or out-of-order one and counts it (core.placement)
        dropped = 0
    else:
        table, dropped = _drop_exact_duplicates(path, table, time_col)
    report.rows[name] = len(table)
    report.duplicates_dropped[name] = dropped
    if dropped:
        report.notes.append(f"{name}: dropped {dropped} exact duplicate row(s)")
    return variant, table[:, time_col], table[:, time_col + 1 :]


def track_length_m(lat_deg: F64, lon_deg: F64) -> float:
    """Length of the polyline through the fixes (m), haversine segments (core.geo)."""
    return float(np.sum(haversine_m(lat_deg[:-1], lon_deg[:-1], lat_deg[1:], lon_deg[1:])))


def _speed_distance_m(speed_t_s: F64, speed_kmh: F64, start_s: float, end_s: float) -> float:
    """Distance (m) integrated from speed (trapezoid) over the samples within [start, end]."""
    inside = (speed_t_s >= start_s) & (speed_t_s <= end_s)
    t, v = speed_t_s[inside], speed_kmh[inside] / 3.6
    return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)))


def decide_latlon_order(
    first: F64, second: F64, gps_t_s: F64, speed_t_s: F64, speed_kmh: F64
) -> tuple[str, str]:
    """Which rtk_pos.csv value column is latitude: (one of the LATLON_* strings, a note).

    A column with |value| > 90 is longitude. Otherwise the track length of each reading is
    compared with the distance integrated from speed over the GPS time span.
    """
    first_big, second_big = bool(np.any(np.abs(first) > 90)), bool(np.any(np.abs(second) > 90))
    if first_big and second_big:
        raise ValueError("both position columns have |value| > 90; neither is a latitude")
    if first_big or second_big:
        order = LATLON_HEADER if first_big else LATLON_QUIRK
        return order, "rtk_pos.csv: a column with |value| > 90 is the longitude"
    odometer_m = _speed_distance_m(speed_t_s, speed_kmh, float(gps_t_s[0]), float(gps_t_s[-1]))
    lat_first_m = track_length_m(first, second)
    lng_first_m = track_length_m(second, first)
    note = (
        f"rtk_pos.csv: track {lat_first_m:.1f} m read lat-first, {lng_first_m:.1f} m read "
        f"lng-first; speed-integrated distance {odometer_m:.1f} m"
    )
    if odometer_m < LATLON_MIN_DISTANCE_M:
        return LATLON_AMBIGUOUS, note + " (too short to decide)"
    lat_first_err = abs(lat_first_m - odometer_m) / odometer_m
    lng_first_err = abs(lng_first_m - odometer_m) / odometer_m
    if abs(lat_first_err - lng_first_err) <= LATLON_DECISION_MARGIN:
        return LATLON_AMBIGUOUS, note
    return (LATLON_QUIRK if lat_first_err < lng_first_err else LATLON_HEADER), note


def read_metadata(session_dir: Path) -> dict[str, Any]:
    path = session_dir / METADATA_FILE
    if not path.is_file():
        return {}
    try:
        metadata = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise _error(path, exc.lineno, f"invalid JSON: {exc.msg}") from exc
    if not isinstance(metadata, dict):
        raise _error(path, 1, "expected a JSON object")
    return metadata


def read_drive(path: str | Path) -> tuple[Drive, ReadReport]:
    """Read one HDD session (the session folder, its general/ or general/csv/) into a Drive.

    Raises HddFormatError, naming the file and line, on anything it cannot read unambiguously.
    """
    csv_dir = find_csv_dir(Path(path))
    session_dir = csv_dir.parent.parent
    report = ReadReport(session_dir=session_dir, variant="", latlon_order="")
    variant, speed_t, speed = _read_table(csv_dir, "vel.csv", report)
    report.variant = variant
    tables = {"vel.csv": (speed_t, speed)}
    for name in REQUIRED_FILES[1:]:
        file_variant, t, values = _read_table(csv_dir, name, report)
        if file_variant != variant:
            raise _error(csv_dir / name, 1, f"{file_variant} header but vel.csv is {variant}")
        tables[name] = (t, values)
    gps_t, pos = tables["rtk_pos.csv"]
    try:
        order, note = decide_latlon_order(pos[:, 0], pos[:, 1], gps_t, speed_t, speed[:, 0])
    except ValueError as exc:
        raise _error(csv_dir / "rtk_pos.csv", None, str(exc)) from exc
    report.latlon_order = order
    report.notes.append(note)
    lat_col = 1 if order == LATLON_HEADER else 0
    ignored = sorted(p.name for p in csv_dir.iterdir() if p.name not in REQUIRED_FILES)
    if ignored:
        report.notes.append(f"ignored: {', '.join(ignored)}")
    drive = Drive(
        name=session_dir.name,
        speed_t_s=speed_t,
        speed_kmh=speed[:, 0].copy(),
        yaw_t_s=tables["yaw.csv"][0],
        yaw_rate_dps_cw=tables["yaw.csv"][1][:, 0].copy(),
        gps_t_s=gps_t,
        lat_deg=pos[:, lat_col].copy(),
        lon_deg=pos[:, 1 - lat_col].copy(),
        metadata=read_metadata(session_dir),
    )
    return drive, report


def hdd_timestamps(unix_t_s: F64) -> tuple[list[str], list[str]]:
    """Both time columns as text: YYYYMMDDhhmmss.fffffffff in UTC, and unix seconds (9 dp).

    Both are built from the same whole seconds and nanoseconds, so they always agree.
    """
    whole = np.floor(unix_t_s).astype(np.int64)
    nanos = np.rint((unix_t_s - whole) * 1e9).astype(np.int64)
    carry = nanos >= 1_000_000_000
    whole, nanos = whole + carry, np.where(carry, nanos - 1_000_000_000, nanos)
    day = (whole // 86_400).astype("datetime64[D]")
    month_start = day.astype("datetime64[M]")
    year = month_start.astype("datetime64[Y]").astype(np.int64) + 1970
    month = month_start.astype(np.int64) % 12 + 1
    day_of_month = (day - month_start).astype(np.int64) + 1
    second_of_day = whole % 86_400
    hours, minutes = second_of_day // 3600, second_of_day % 3600 // 60
    clock = hours * 10_000 + minutes * 100 + second_of_day % 60
    stamp = ((year * 100 + month) * 100 + day_of_month) * 1_000_000 + clock
    nanos_list = nanos.tolist()
    stamps = [f"{s}.{n:09d}" for s, n in zip(stamp.tolist(), nanos_list, strict=True)]
    unix = [f"{s}.{n:09d}" for s, n in zip(whole.tolist(), nanos_list, strict=True)]
    return stamps, unix


def course_deg(lat_deg: F64, lon_deg: F64) -> F64:
    """Course over ground at each fix (deg, 0 = north, clockwise), toward the next fix.

    The last fix, and fixes where the car stands still, repeat the previous course.
    """
    if len(lat_deg) < 2:
        return np.zeros(len(lat_deg))
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    dlon = np.diff(lon)
    east = np.sin(dlon) * np.cos(lat[1:])
    north = np.cos(lat[:-1]) * np.sin(lat[1:]) - np.sin(lat[:-1]) * np.cos(lat[1:]) * np.cos(dlon)
    course = np.degrees(np.arctan2(east, north)) % 360.0
    moving = (east != 0) | (north != 0)
    last_moving = np.maximum.accumulate(np.where(moving, np.arange(len(course)), 0))
    course = course[last_moving]
    return np.append(course, course[-1])


def _check_stream(name: str, times: F64, columns: Iterable[F64]) -> None:
    """Raise ValueError unless the stream can be written and read back unchanged."""
    t_s = np.asarray(times, dtype=np.float64)
    values = [np.asarray(c) for c in columns]
    if t_s.ndim != 1 or len(t_s) == 0:
        raise ValueError(f"Drive.{name}: expected a non-empty 1-D time array")
    if any(v.shape != t_s.shape for v in values):
        raise ValueError(f"Drive.{name}: value arrays do not match the {len(t_s)} timestamps")
    if not all(np.isfinite(v).all() for v in [t_s, *values]):
        raise ValueError(f"Drive.{name}: NaN or inf in the stream")
    if t_s[0] < 0 or np.any(np.diff(t_s) <= 0):
        raise ValueError(f"Drive.{name}: times must be >= 0 and strictly increasing")


def _write_csv(path: Path, variant: str, t_s: F64, columns: list[F64], fmt: str) -> None:
    """One HDD file: header, then time column(s) and value columns formatted with ``fmt``."""
    stamps, unix = hdd_timestamps(t_s)
    times = zip(stamps, unix, strict=True) if variant == "2017" else zip(unix, strict=True)
    values = zip(*(c.tolist() for c in columns), strict=True)
    lines = [",".join(tc) + "," + fmt % v for tc, v in zip(times, values, strict=True)]
    header = "# " + ",".join(header_columns(path.name, variant))
    path.write_text(header + "\n" + "\n".join(lines) + "\n", encoding="utf-8")


def write_drive(drive: Drive, session_dir: str | Path, variant: str = "2017") -> Path:
    """Write ``drive`` as an HDD session under ``session_dir``; returns its general/csv folder.

    rtk_pos.csv keeps the release quirk (latitude first under a ``lng,lat`` header). The first
    column of the 2017 variant is the unix time as a UTC date. ``drive.metadata`` goes to
    gpsguard_session.json; when it is empty, a stale gpsguard_session.json is removed so a
    later read does not pick it up.
    """
    header_columns("vel.csv", variant)
    _check_stream("speed", drive.speed_t_s, [drive.speed_kmh])
    _check_stream("yaw", drive.yaw_t_s, [drive.yaw_rate_dps_cw])
    _check_stream("gps", drive.gps_t_s, [drive.lat_deg, drive.lon_deg])
    session_dir = Path(session_dir)
    metadata_text = json.dumps(drive.metadata, sort_keys=True, indent=2) + "\n"
    csv_dir = session_dir / "general" / "csv"
    csv_dir.mkdir(parents=True, exist_ok=True)
    _write_csv(csv_dir / "vel.csv", variant, drive.speed_t_s, [drive.speed_kmh], "%.6f")
    _write_csv(csv_dir / "yaw.csv", variant, drive.yaw_t_s, [drive.yaw_rate_dps_cw], "%.6f")
    position = [drive.lat_deg, drive.lon_deg]
    _write_csv(csv_dir / "rtk_pos.csv", variant, drive.gps_t_s, position, "%.9f,%.9f")
    course = course_deg(drive.lat_deg, drive.lon_deg)
    track = [course, course, np.zeros_like(course), np.zeros_like(course)]
    _write_csv(csv_dir / "rtk_track.csv", variant, drive.gps_t_s, track, "%.6f,%.6f,%.6f,%.6f")
    metadata_path = session_dir / METADATA_FILE
    if drive.metadata:
        metadata_path.write_text(metadata_text, encoding="utf-8")
    else:
        metadata_path.unlink(missing_ok=True)
    return csv_dir
