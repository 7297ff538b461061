"""Writing NMEA 0183 sentences (GGA, RMC, VTG, GST) with their checksums: what the replay bench,
the demo and the test fixtures send as a receiver would. Not part of the daemon, which only
reads NMEA (``gpsguard.nmea``)."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from functools import reduce
from operator import xor

from gpsguard.nmea import KNOT_MPS, MAX_SPEED_MPS


def with_checksum(body: str) -> str:
    """``"$" + body + "*hh\\r\\n"``; ``body`` is the text between '$' and '*' (e.g. "GPGGA,...")."""
    if not body or not body.isascii() or not body.isprintable() or "$" in body or "*" in body:
        raise ValueError(f"NMEA body must be printable ASCII without '$' or '*': {body!r}")
    checksum = reduce(xor, body.encode("ascii"), 0)
    return f"${body}*{checksum:02X}\r\n"


def _utc_centiseconds(utc: datetime) -> datetime:
    """A naive UTC datetime rounded to 10 ms (aware datetimes are converted to UTC first)."""
    if utc.tzinfo is not None:
        utc = utc.astimezone(UTC).replace(tzinfo=None)
    return utc.replace(microsecond=0) + timedelta(milliseconds=10 * round(utc.microsecond / 10_000))


def _hhmmss(utc: datetime) -> str:
    return f"{utc:%H%M%S}.{utc.microsecond // 10_000:02d}"


def _ddmm(value_deg: float | None, degree_digits: int, hemispheres: str, decimals: int) -> str:
    """Signed degrees → "(d)ddmm.mmmmmm,H", or "," when unknown."""
    if value_deg is None:
        return ","
    limit = 90.0 if degree_digits == 2 else 180.0
    if not math.isfinite(value_deg) or abs(value_deg) > limit:
        raise ValueError(f"coordinate {value_deg} outside ±{limit:g} degrees")
    if not 4 <= decimals <= 7:
        raise ValueError(f"minute_decimals must be 4-7, got {decimals}")
    scale = 10**decimals
    # Integer arithmetic, so 59.9999999' rounds up into the next degree instead of to 60'.
    degrees, minutes = divmod(round(abs(value_deg) * 60 * scale), 60 * scale)
    hemisphere = hemispheres[0] if value_deg >= 0 else hemispheres[1]
    text = f"{degrees:0{degree_digits}d}{minutes // scale:02d}.{minutes % scale:0{decimals}d}"
    return f"{text},{hemisphere}"


def _optional(value: float | None, fmt: str) -> str:
    return "" if value is None else format(value, fmt)


def _check_talker(talker: str) -> None:
    if len(talker) != 2 or not talker.isalnum() or not talker.isupper():
        raise ValueError(f"talker must be two upper-case characters, got {talker!r}")


def _knots(speed_mps: float | None) -> float | None:
    if speed_mps is not None and not 0.0 <= speed_mps <= MAX_SPEED_MPS:
        raise ValueError(f"speed {speed_mps} m/s outside 0-{MAX_SPEED_MPS:g}")
    return None if speed_mps is None else speed_mps / KNOT_MPS


def format_gga(utc: datetime, lat_deg: float | None, lon_deg: float | None, *, fix_valid: bool = True,
               satellites: int = 12, hdop: float | None = 0.8, altitude_m: float | None = 0.0,
               talker: str = "GP", minute_decimals: int = 6, quality: int = 1) -> str:
    """A GGA sentence with CRLF; fix quality ``quality`` (1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK
    float) if ``fix_valid`` else 0; altitude in metres."""
    _check_talker(talker)
    if not 0 <= satellites <= 99:
        raise ValueError(f"satellites must be 0-99, got {satellites}")
    if not 1 <= quality <= 5:
        raise ValueError(f"fix quality must be 1-5, got {quality}")
    utc = _utc_centiseconds(utc)
    body = (f"{talker}GGA,{_hhmmss(utc)},{_ddmm(lat_deg, 2, 'NS', minute_decimals)},"
            f"{_ddmm(lon_deg, 3, 'EW', minute_decimals)},{quality if fix_valid else 0},{satellites:02d},"
            f"{_optional(hdop, '.2f')},{_optional(altitude_m, '.1f')},M,0.0,M,,")
    return with_checksum(body)


def format_rmc(utc: datetime, lat_deg: float | None, lon_deg: float | None, speed_mps: float | None,
               course_deg: float | None, *, fix_valid: bool = True, talker: str = "GP",
               minute_decimals: int = 6) -> str:
    """An RMC sentence (NMEA 2.3, with mode indicator) with CRLF; speed in m/s, course in degrees."""
    _check_talker(talker)
    utc = _utc_centiseconds(utc)
    body = (f"{talker}RMC,{_hhmmss(utc)},{'A' if fix_valid else 'V'},"
            f"{_ddmm(lat_deg, 2, 'NS', minute_decimals)},{_ddmm(lon_deg, 3, 'EW', minute_decimals)},"
            f"{_optional(_knots(speed_mps), '.3f')},{_optional(course_deg, '.2f')},{utc:%d%m%y},,,"
            f"{'A' if fix_valid else 'N'}")
    return with_checksum(body)


def format_vtg(speed_mps: float | None, course_deg: float | None, *, fix_valid: bool = True,
               talker: str = "GP") -> str:
    """A VTG sentence (NMEA 2.3) with CRLF; speed in m/s, course in degrees true."""
    _check_talker(talker)
    knots = _knots(speed_mps)
    kmh = None if speed_mps is None else speed_mps * 3.6
    body = (f"{talker}VTG,{_optional(course_deg, '.2f')},T,,M,{_optional(knots, '.3f')},N,"
            f"{_optional(kmh, '.3f')},K,{'A' if fix_valid else 'N'}")
    return with_checksum(body)


def format_gst(utc: datetime, lat_sigma_m: float, lon_sigma_m: float, alt_sigma_m: float, *,
               talker: str = "GP") -> str:
    """A GST sentence with CRLF: the receiver's σ of latitude, longitude and altitude (m);
    the error ellipse is given as the two axes' σ (no orientation)."""
    _check_talker(talker)
    sigmas = (lat_sigma_m, lon_sigma_m, alt_sigma_m)
    if not all(math.isfinite(s) and s >= 0.0 for s in sigmas):
        raise ValueError(f"GST sigmas must be finite and >= 0, got {sigmas}")
    utc = _utc_centiseconds(utc)
    major, minor = max(lat_sigma_m, lon_sigma_m), min(lat_sigma_m, lon_sigma_m)
    rms = math.hypot(lat_sigma_m, lon_sigma_m)
    body = (f"{talker}GST,{_hhmmss(utc)},{rms:.3f},{major:.3f},{minor:.3f},0.0,"
            f"{lat_sigma_m:.3f},{lon_sigma_m:.3f},{alt_sigma_m:.3f}")
    return with_checksum(body)
