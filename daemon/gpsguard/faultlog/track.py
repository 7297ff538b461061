"""The tracks of an event's freeze frame: GPS fixes from its NMEA, and the track
dead-reckoned from its CAN speed and yaw rate, both east/north in m."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.faultlog.reader import Event, freeze_files

DAY_S = 86_400.0


class MissingFreezeFrame(ValueError):
    """The event's freeze-frame NMEA is not there (freeze frames off, pruned, or lost)."""


@dataclass(frozen=True)
class Fixes:
    """GPS fixes from NMEA: UTC time of day (s), latitude/longitude (deg), course (deg or NaN)."""

    tod_s: NDArray[np.float64]
    lat_deg: NDArray[np.float64]
    lon_deg: NDArray[np.float64]
    course_deg: NDArray[np.float64]


def parse_fixes(lines: list[str]) -> Fixes:
    """Valid RMC and GGA positions, one per time of day (RMC preferred); bad lines skipped."""
    import pynmea2

    by_time: dict[float, tuple[float, float, float]] = {}
    for line in lines:
        try:
            msg = pynmea2.parse(line.strip())
            kind = getattr(msg, "sentence_type", "")
            valid = ((kind == "RMC" and msg.status == "A")
                     or (kind == "GGA" and int(msg.gps_qual or 0) > 0))
            if not valid:
                continue
            ts = msg.timestamp
            tod = ts.hour * 3600 + ts.minute * 60 + ts.second + ts.microsecond / 1e6
            course = float(msg.true_course) if kind == "RMC" and msg.true_course else math.nan
            position = (float(msg.latitude), float(msg.longitude), course)
        except (pynmea2.ParseError, ValueError, AttributeError, TypeError):
            continue
        if kind == "RMC" or tod not in by_time:
            by_time[tod] = position
    times = sorted(by_time)
    columns = np.array([by_time[t] for t in times], dtype=np.float64).reshape(-1, 3)
    return Fixes(np.array(times, dtype=np.float64), columns[:, 0], columns[:, 1], columns[:, 2])


def dead_reckon(t_s: NDArray[np.float64], speed_mps: NDArray[np.float64],
                yaw_rate_rps: NDArray[np.float64],
                heading0_rad: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """East/north track (m, from 0, 0): Σ v·dt·(cos ψ, sin ψ), ψ = ψ0 + Σ r·dt.

    ψ is counter-clockwise from east, the yaw rate positive left; each step uses the
    values at its start.
    """
    dt = np.diff(t_s)
    psi = heading0_rad + np.concatenate([[0.0], np.cumsum(yaw_rate_rps[:-1] * dt)])
    step = speed_mps[:-1] * dt
    east = np.concatenate([[0.0], np.cumsum(step * np.cos(psi[:-1]))])
    north = np.concatenate([[0.0], np.cumsum(step * np.sin(psi[:-1]))])
    return east, north


def decode_motion(log_path: Path, dbc: Path, mapping: dict[str, Any]) -> tuple[
        NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(speed t, speed m/s, yaw t, yaw rate rad/s positive left) from a candump log."""
    import can
    import cantools

    from gpsguard.config import SPEED_UNITS, YAW_POSITIVE, YAW_RATE_UNITS

    try:
        db = cantools.database.load_file(dbc, strict=False)
    except cantools.database.Error as exc:
        raise ValueError(f"{dbc}: not a loadable DBC: {exc}") from exc
    speed, yaw = mapping["speed"], mapping["yaw_rate"]
    speed_msg = db.get_message_by_name(speed["message"])  # type: ignore[union-attr]
    yaw_msg = db.get_message_by_name(yaw["message"])  # type: ignore[union-attr]
    v_scale = SPEED_UNITS[speed["unit"]]
    r_scale = YAW_RATE_UNITS[yaw["unit"]] * YAW_POSITIVE[yaw.get("positive", "left")]
    speeds: list[tuple[float, float]] = []
    rates: list[tuple[float, float]] = []
    try:
        frames = list(can.LogReader(str(log_path)))
    except (ValueError, IndexError) as exc:
        raise ValueError(f"{log_path}: not a readable candump log: {exc}") from exc
    for msg in frames:
        for target, message, signal, scale in ((speeds, speed_msg, speed["signal"], v_scale),
                                               (rates, yaw_msg, yaw["signal"], r_scale)):
            if msg.arbitration_id == message.frame_id:
                try:
                    value = message.decode(bytes(msg.data), decode_choices=False)[signal]
                except (cantools.database.DecodeError, KeyError, ValueError):
                    continue  # a damaged frame costs only itself
                target.append((msg.timestamp, float(value) * scale))  # type: ignore[arg-type]
    sv = np.array(speeds, dtype=np.float64).reshape(-1, 2)
    yr = np.array(rates, dtype=np.float64).reshape(-1, 2)
    return sv[:, 0], sv[:, 1], yr[:, 0], yr[:, 1]


def _mapping_and_dbc(onset: dict[str, Any], dbc: Path | None) -> tuple[dict[str, Any], Path]:
    mapping = onset.get("can")
    if not isinstance(mapping, dict) or "speed" not in mapping or "yaw_rate" not in mapping:
        raise ValueError("the onset record has no 'can' mapping (speed/yaw_rate signals)")
    named = mapping.get("dbc")
    named_path = named.get("path") if isinstance(named, dict) else named
    if dbc is None:
        if not named_path or not Path(named_path).exists():
            raise ValueError(f"the record's DBC {named_path!r} is not here; pass --dbc")
        dbc = Path(named_path)
    return mapping, dbc


@dataclass
class Track:
    """East/north (m) from the freeze frame's first fix: the GPS fixes, the track
    dead-reckoned from the onset's fix (None without usable CAN), the onset's fix, and the
    index of the fix the dead reckoning starts from (the onset's, else the first)."""

    gps_en: tuple[NDArray[np.float64], NDArray[np.float64]]
    dr_en: tuple[NDArray[np.float64], NDArray[np.float64]] | None
    onset_en: tuple[float, float] | None
    onset_index: int = 0


def event_track(event: Event, directory: Path, dbc: Path | None) -> Track:
    """The event's tracks; raises ValueError when its freeze-frame NMEA is missing or
    holds no fix, or its CAN cannot be decoded."""
    from gpsguard.core.geo import LocalFrame

    onset = event.onset or {}
    files = {p.suffix: p for p in freeze_files(event, directory)}
    if ".nmea" not in files or not files[".nmea"].is_file():
        raise MissingFreezeFrame(f"event {event.event_id}: no freeze-frame NMEA file, "
                                 "so no track (freeze frames off, pruned or lost)")
    fixes = parse_fixes(files[".nmea"].read_text(encoding="ascii", errors="replace").splitlines())
    if fixes.tod_s.size == 0:
        raise ValueError(f"{files['.nmea']}: no valid RMC/GGA fix")
    frame = LocalFrame(float(fixes.lat_deg[0]), float(fixes.lon_deg[0]))
    gps_e, gps_n = frame.to_east_north(fixes.lat_deg, fixes.lon_deg)
    fix = _fix_of(onset)
    onset_en = None
    if isinstance(fix.get("lat_deg"), int | float) and isinstance(fix.get("lon_deg"), int | float):
        e, n = frame.to_east_north(fix["lat_deg"], fix["lon_deg"])
        onset_en = (float(e), float(n))
    start = _dead_reckoning_start(fixes, onset)
    k = 0 if start is None else start[1]
    dr = None
    if ".log" in files and files[".log"].is_file():
        mapping, dbc_path = _mapping_and_dbc(onset, dbc)
        vt, v, rt, r = decode_motion(files[".log"], dbc_path, mapping)
        keep = vt >= (start[0] if start is not None else (vt[0] if vt.size else 0.0))
        if keep.sum() >= 2:
            rate = np.interp(vt[keep], rt, r) if rt.size else np.zeros(int(keep.sum()))
            east, north = dead_reckon(vt[keep], v[keep], rate,
                                      _heading_at(fixes, gps_e, gps_n, k))
            dr = (east + gps_e[k], north + gps_n[k])
    return Track((gps_e, gps_n), dr, onset_en, k)


def _fix_of(onset: dict[str, Any]) -> dict[str, Any]:
    fix = onset.get("gps_fix")
    return fix if isinstance(fix, dict) else {}


def _dead_reckoning_start(fixes: Fixes, onset: dict[str, Any]) -> tuple[float, int] | None:
    """(time on the freeze frame's clock, index of the fix) of the onset's fix, tied
    through the onset record: its ``monotonic_s`` (the clock of the CAN timestamps) and its
    fix's UTC time of day. None when the record cannot tie them (then: the first fix)."""
    fix = _fix_of(onset)
    fix_tod, onset_s = fix.get("utc_time_s"), onset.get("monotonic_s")
    if (isinstance(fix_tod, bool) or not isinstance(fix_tod, int | float)
            or not isinstance(onset_s, int | float) or not math.isfinite(fix_tod)):
        return None
    apart = (fixes.tod_s - float(fix_tod) + DAY_S / 2) % DAY_S - DAY_S / 2
    k = int(np.argmin(np.abs(apart)))
    return float(onset_s) + float(apart[k]), k


def _heading_at(fixes: Fixes, east: NDArray[np.float64], north: NDArray[np.float64],
                k: int) -> float:
    """ψ (rad, CCW from east) at fix ``k``: its course, else the direction to the next fix
    more than 1 m away."""
    if math.isfinite(fixes.course_deg[k]):
        return math.radians(90.0 - float(fixes.course_deg[k]))
    far = np.nonzero(np.hypot(east[k:] - east[k], north[k:] - north[k]) > 1.0)[0]
    if not far.size:
        return 0.0
    j = k + int(far[0])
    return math.atan2(float(north[j] - north[k]), float(east[j] - east[k]))
