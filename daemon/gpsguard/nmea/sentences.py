"""NMEA sentences: one sentence's text checked and parsed into what it says (a ``Part``).

Checksums and sentence types are pynmea2's; the fields of GGA, RMC, VTG, GNS and GST are read
here, strictly: a value that does not parse or is out of range makes the sentence bad, of
one of ``BAD_KINDS``. Pure: text in, a ``Part`` or ``BadSentence`` out.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from datetime import date

import pynmea2

KNOT_MPS = 1852.0 / 3600.0
"""One knot in m/s."""
USED_TYPES = frozenset({"GGA", "RMC", "VTG", "GNS", "GST"})
"""Sentence types an epoch is built from; every other type is only counted."""
TALKERS = frozenset({"GP", "GN", "GL", "GA", "BD", "GB", "QZ"})
"""GNSS talkers whose GGA/RMC/VTG/GNS/GST are used."""
BAD_KINDS = ("checksum_error", "no_checksum", "truncated", "parse_error", "unknown_type",
             "out_of_range", "overlong")
"""Every kind of bad sentence, as the keys of ``NmeaStats.bad_by_kind``."""
MAX_SPEED_MPS = 200.0
MAX_SIGMA_M = 100_000.0
"""Largest GST standard deviation taken (m); more is out of range."""

_USABLE_MODES = frozenset("ADPRF")
"""Mode indicators of a usable fix (autonomous, differential, precise, RTK, float RTK).
E (dead reckoning), M (manual), S (simulator) and N (none) are not."""
_USABLE_GGA_QUALITY = range(1, 6)
"""GGA qualities 1-5 are fixes; 6 (dead reckoning), 7 (manual) and 8 (simulation) are not."""

_CHECKSUM_TAIL = re.compile(r"\*[0-9A-Fa-f]{2}$")
_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)$")
_NOT_FINITE = frozenset({"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "-infinity"})
_TIME = re.compile(r"^(\d{2})(\d{2})(\d{2}(?:\.\d+)?)$")
_DDMM = re.compile(r"^(\d+)(\d{2}(?:\.\d*)?)$")
_GNS_MODE = re.compile(r"^[ADEFMNPRS]+$")


class BadSentence(Exception):
    """The sentence is bad, of ``kind`` (one of ``BAD_KINDS``)."""

    def __init__(self, kind: str) -> None:
        super().__init__(kind)
        self.kind = kind


@dataclass(frozen=True)
class Part:
    """What one used sentence says; fields it does not carry stay None."""

    kind: str
    raw: str
    utc_time_s: float | None
    valid: bool | None = None
    """The sentence's own fix flag; None when it has none (VTG)."""
    lat_deg: float | None = None
    lon_deg: float | None = None
    speed_mps: float | None = None
    course_deg: float | None = None
    satellites: int | None = None
    hdop: float | None = None
    altitude_m: float | None = None
    fix_quality: int | None = None
    utc_date: date | None = None
    gns_mode: str | None = None
    lat_sigma_m: float | None = None
    """GST: the receiver's own σ of latitude error (m)."""
    lon_sigma_m: float | None = None
    """GST: the receiver's own σ of longitude error (m)."""


def _number(text: str, lo: float, hi: float) -> float | None:
    if text == "":
        return None
    if text.lower() in _NOT_FINITE:
        raise BadSentence("out_of_range")
    if not _NUMBER.match(text):
        raise BadSentence("parse_error")
    value = float(text)
    if not lo <= value <= hi:
        raise BadSentence("out_of_range")
    return value


def _integer(text: str, lo: int, hi: int) -> int | None:
    if text == "":
        return None
    if not text.isdigit():
        raise BadSentence("parse_error")
    value = int(text)
    if not lo <= value <= hi:
        raise BadSentence("out_of_range")
    return value


def _time_of_day(text: str) -> float | None:
    """hhmmss[.ss] → UTC seconds of day."""
    if text == "":
        return None
    match = _TIME.match(text)
    if not match:
        raise BadSentence("parse_error")
    hours, minutes, seconds = int(match[1]), int(match[2]), float(match[3])
    if hours > 23 or minutes > 59 or seconds >= 61.0:
        raise BadSentence("out_of_range")
    return hours * 3600.0 + minutes * 60.0 + seconds


def _date(text: str) -> date | None:
    """ddmmyy → date (years 2000-2099)."""
    if text == "":
        return None
    if len(text) != 6 or not text.isdigit():
        raise BadSentence("parse_error")
    try:
        return date(2000 + int(text[4:6]), int(text[2:4]), int(text[0:2]))
    except ValueError:
        raise BadSentence("out_of_range") from None


def _angle(value: str, hemisphere: str, positive: str, negative: str, limit_deg: float) -> float | None:
    """(d)ddmm.mmmm plus N/S or E/W → signed degrees."""
    if value == "" and hemisphere == "":
        return None
    match = _DDMM.match(value)
    if not match or hemisphere not in (positive, negative):
        raise BadSentence("parse_error")
    minutes = float(match[2])
    degrees = int(match[1]) + minutes / 60.0
    if minutes >= 60.0 or degrees > limit_deg:
        raise BadSentence("out_of_range")
    return degrees if hemisphere == positive else -degrees


def _fields(data: list[str], least: int, most: int) -> list[str]:
    if not least <= len(data) <= most:
        raise BadSentence("parse_error")
    return data + [""] * (most - len(data))


def _position(time_s: float | None, f: list[str], valid: bool) -> tuple[float | None, float | None]:
    """Latitude and longitude from fields f[0:4]; a valid-flagged fix must have them and a time."""
    lat = _angle(f[0], f[1], "N", "S", 90.0)
    lon = _angle(f[2], f[3], "E", "W", 180.0)
    if valid and (time_s is None or lat is None or lon is None):
        raise BadSentence("out_of_range")
    return lat, lon


def _decode_gga(data: list[str], raw: str) -> Part:
    f = _fields(data, 14, 15)
    time_s = _time_of_day(f[0])
    quality = _integer(f[5], 0, 8)
    if quality is None:
        raise BadSentence("parse_error")
    valid = quality in _USABLE_GGA_QUALITY
    lat, lon = _position(time_s, f[1:5], valid)
    return Part("GGA", raw, time_s, valid=valid, lat_deg=lat, lon_deg=lon, fix_quality=quality,
                 satellites=_integer(f[6], 0, 99), hdop=_number(f[7], 0.0, 100.0),
                 altitude_m=_number(f[8], -10_000.0, 100_000.0))


def _decode_rmc(data: list[str], raw: str) -> Part:
    f = _fields(data, 11, 13)
    time_s = _time_of_day(f[0])
    if f[1] not in ("A", "V") or f[11] not in ("", *"ADEFMNPRS"):
        raise BadSentence("parse_error")
    valid = f[1] == "A" and (f[11] == "" or f[11] in _USABLE_MODES)
    lat, lon = _position(time_s, f[2:6], valid)
    knots = _number(f[6], 0.0, MAX_SPEED_MPS / KNOT_MPS)
    return Part("RMC", raw, time_s, valid=valid, lat_deg=lat, lon_deg=lon,
                 speed_mps=None if knots is None else knots * KNOT_MPS,
                 course_deg=_number(f[7], 0.0, 360.0), utc_date=_date(f[8]))


def _decode_vtg(data: list[str], raw: str) -> Part:
    f = _fields(data, 8, 9)
    if f[8] not in ("", *"ADEFMNPRS"):
        raise BadSentence("parse_error")
    course = _number(f[0], 0.0, 360.0)
    knots = _number(f[4], 0.0, MAX_SPEED_MPS / KNOT_MPS)
    kmh = _number(f[6], 0.0, MAX_SPEED_MPS * 3.6)
    if f[8] not in ("", *_USABLE_MODES):
        return Part("VTG", raw, None)
    if kmh is not None:
        return Part("VTG", raw, None, speed_mps=kmh / 3.6, course_deg=course)
    return Part("VTG", raw, None, speed_mps=None if knots is None else knots * KNOT_MPS,
                 course_deg=course)


def _decode_gns(data: list[str], raw: str) -> Part:
    f = _fields(data, 12, 13)
    time_s = _time_of_day(f[0])
    if not _GNS_MODE.match(f[5]):
        raise BadSentence("parse_error")
    valid = any(mode in _USABLE_MODES for mode in f[5])
    lat, lon = _position(time_s, f[1:5], valid)
    return Part("GNS", raw, time_s, valid=valid, lat_deg=lat, lon_deg=lon, gns_mode=f[5],
                 satellites=_integer(f[6], 0, 99), hdop=_number(f[7], 0.0, 100.0),
                 altitude_m=_number(f[8], -10_000.0, 100_000.0))


def _decode_gst(data: list[str], raw: str) -> Part:
    """GST: time, RMS, σ of the error ellipse's axes, its orientation, σ lat, σ lon, σ alt."""
    f = _fields(data, 8, 8)
    for text in (f[1], f[2], f[3], f[7]):
        _number(text, 0.0, MAX_SIGMA_M)
    _number(f[4], 0.0, 360.0)
    return Part("GST", raw, _time_of_day(f[0]), lat_sigma_m=_number(f[5], 0.0, MAX_SIGMA_M),
                lon_sigma_m=_number(f[6], 0.0, MAX_SIGMA_M))


_DECODERS: dict[str, Callable[[list[str], str], Part]] = {
    "GGA": _decode_gga, "RMC": _decode_rmc, "VTG": _decode_vtg, "GNS": _decode_gns,
    "GST": _decode_gst,
}



def parse(text: str, by_newline: bool, require_checksum: bool) -> tuple[str, str, list[str]]:
    """(type, talker, fields) of a sentence, e.g. ("GGA", "GN", [...]) or ("PUBX", "", [...])."""
    if not by_newline and not _CHECKSUM_TAIL.search(text):
        raise BadSentence("truncated")
    if require_checksum and "*" not in text:
        raise BadSentence("no_checksum")
    try:
        message = pynmea2.parse(text, check=require_checksum)
    except pynmea2.ChecksumError:
        raise BadSentence("checksum_error") from None
    except pynmea2.SentenceTypeError:
        raise BadSentence("unknown_type") from None
    # pynmea2's proprietary constructors index into the fields: short ones raise IndexError.
    except (pynmea2.ParseError, ValueError, AttributeError, IndexError, KeyError):
        raise BadSentence("parse_error") from None
    if isinstance(message, pynmea2.TalkerSentence):
        return str(message.sentence_type), str(message.talker), list(message.data)
    if isinstance(message, pynmea2.ProprietarySentence):
        return "P" + str(message.manufacturer), "", list(message.data)
    return "QUERY", str(message.talker), []


def decode(name: str, talker: str, data: list[str], text: str) -> Part | None:
    """What a parsed sentence says, if it is of a used type from a GNSS talker."""
    return _DECODERS[name](data, text) if name in USED_TYPES and talker in TALKERS else None
