"""Streaming NMEA 0183 reader: raw serial bytes in, one merged GPS epoch per receiver fix out.

Pure: no I/O and no clock. Receive times come in with the bytes (``feed``) and the current
time with ``flush``. Bad input (binary garbage, bad checksums, absurd values, ...) is
counted by kind in ``NmeaReader.stats`` and dropped; the sentences around it still count.
The rules are written out in docs/gps-input.md.
"""

from __future__ import annotations

import math
import re
import statistics
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, date, datetime, timedelta
from functools import reduce
from operator import xor
from typing import TypeVar

import pynmea2

KNOT_MPS = 1852.0 / 3600.0
"""One knot in m/s."""
USED_TYPES = frozenset({"GGA", "RMC", "VTG", "GNS"})
"""Sentence types an epoch is built from; every other type is only counted."""
TALKERS = frozenset({"GP", "GN", "GL", "GA", "BD", "GB", "QZ"})
"""GNSS talkers whose GGA/RMC/VTG/GNS are used."""
BAD_KINDS = ("checksum_error", "no_checksum", "truncated", "parse_error", "unknown_type",
             "out_of_range", "overlong")
"""Every kind of bad sentence, as the keys of ``NmeaStats.bad_by_kind``."""
MAX_SPEED_MPS = 200.0
MAX_SENTENCE_NAMES = 64
"""Distinct names kept in ``NmeaStats.sentences``; more (a stream of made-up proprietary
names, each with a valid checksum) are counted under ``OTHER_SENTENCES``, so memory stays bounded."""
OTHER_SENTENCES = "other"
MAX_PARTS_PER_EPOCH = 16
"""Bounds one epoch (a receiver stuck on one UTC time must not grow it without limit)."""
RATE_WINDOW = 25
"""Epoch intervals the rate estimate takes its median over."""
SECONDS_PER_DAY = 86400.0

_USABLE_MODES = frozenset("ADPRF")
"""Mode indicators of a usable fix (autonomous, differential, precise, RTK, float RTK).
E (dead reckoning), M (manual), S (simulator) and N (none) are not."""
_USABLE_GGA_QUALITY = range(1, 6)
"""GGA qualities 1-5 are fixes; 6 (dead reckoning), 7 (manual) and 8 (simulation) are not."""

_NOT_TEXT = re.compile(rb"[^\x20-\x23\x25-\x7e]")
"""Ends a sentence's text: a line ending, the next '$', or a binary byte."""
_LOOKS_LIKE_ADDRESS = re.compile(r"^\$[A-Z][A-Z0-9]{4},")
_CHECKSUM_TAIL = re.compile(r"\*[0-9A-Fa-f]{2}$")
_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)$")
_NOT_FINITE = frozenset({"nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "-infinity"})
_TIME = re.compile(r"^(\d{2})(\d{2})(\d{2}(?:\.\d+)?)$")
_DDMM = re.compile(r"^(\d+)(\d{2}(?:\.\d*)?)$")
_GNS_MODE = re.compile(r"^[ADEFMNPRS]+$")
_BLANKS = b" \t\r\n"
_CR, _LF, _DOLLAR = 0x0D, 0x0A, 0x24


@dataclass(frozen=True)
class NmeaConfig:
    epoch_timeout_s: float = 0.15
    """A pending epoch is complete once no sentence arrived for this long (s)."""
    require_checksum: bool = True
    """Drop sentences without ``*hh`` (counted as ``no_checksum``)."""
    max_line_chars: int = 120
    """Longer lines are dropped as ``overlong`` (NMEA allows 82 characters)."""
    learn_epochs: int = 3
    """Consecutive epochs that must show the same sentence set before it is learnt."""

    def __post_init__(self) -> None:
        if not self.epoch_timeout_s > 0:
            raise ValueError(f"nmea.epoch_timeout_s must be > 0 s, got {self.epoch_timeout_s}")
        if self.max_line_chars < 82:
            raise ValueError(f"nmea.max_line_chars must be >= 82, got {self.max_line_chars}")
        if self.learn_epochs < 1:
            raise ValueError(f"nmea.learn_epochs must be >= 1, got {self.learn_epochs}")


@dataclass(frozen=True)
class GpsEpoch:
    """One receiver fix, merged from the GGA/RMC/VTG/GNS sentences sharing its UTC time."""

    utc_time_s: float
    """UTC seconds of day (hhmmss.ss of the sentences)."""
    utc_date: date | None
    valid: bool
    """A usable fix; False means "GPS unavailable", never a sign of spoofing."""
    lat_deg: float | None
    lon_deg: float | None
    speed_mps: float | None
    course_deg: float | None
    """Course over ground, degrees clockwise from true north."""
    satellites: int | None
    hdop: float | None
    fix_quality: int | None
    """GGA quality indicator (0 = no fix); None without GGA."""
    sentence_types: tuple[str, ...]
    """Used types in arrival order, e.g. ("RMC", "VTG", "GGA")."""
    receive_s: float
    """Receive time of the epoch's last sentence, as passed to ``feed``."""
    raw_lines: tuple[str, ...]
    """The epoch's sentences as received (no line ending), for a fault log's freeze frame."""
    altitude_m: float | None = None
    gns_mode: str | None = None

    @property
    def has_position(self) -> bool:
        """A usable fix that gives a position (a valid RMC alone can lack one)."""
        return self.valid and self.lat_deg is not None and self.lon_deg is not None


@dataclass
class NmeaStats:
    """Counters of everything the reader has seen."""

    sentences: dict[str, int] = field(default_factory=dict)
    """Accepted sentences by type ("RMC", "GSV", proprietary as "PUBX", ...); at most
    ``MAX_SENTENCE_NAMES`` names, the rest under "other"."""
    bad_by_kind: dict[str, int] = field(default_factory=lambda: dict.fromkeys(BAD_KINDS, 0))
    epochs: int = 0
    valid_fixes: int = 0
    garbage_bytes: int = 0
    """Non-blank bytes outside any sentence (binary protocols, line noise)."""
    late_sentences: int = 0
    """Good sentences for an epoch that was already emitted; dropped."""
    untimed_epochs: int = 0
    """Epochs without a UTC time (cold start: empty time fields, or a lone VTG); not emitted."""
    examples: dict[str, str] = field(default_factory=dict)
    """The first offending line of each bad kind, so the caller can log each kind once."""

    @property
    def checksum_errors(self) -> int:
        return self.bad_by_kind["checksum_error"]

    @property
    def overlong(self) -> int:
        return self.bad_by_kind["overlong"]

    @property
    def bad_sentences(self) -> int:
        return sum(self.bad_by_kind.values())


class _BadSentence(Exception):
    def __init__(self, kind: str) -> None:
        super().__init__(kind)
        self.kind = kind


@dataclass(frozen=True)
class _Part:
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


@dataclass
class _Pending:
    utc_time_s: float | None
    activity_s: float
    """Receive time of the last sentence of any type (s), for the timeout."""
    receive_s: float = 0.0
    parts: list[_Part] = field(default_factory=list)

    @property
    def types(self) -> set[str]:
        return {p.kind for p in self.parts}


@dataclass
class _Closed:
    """The last emitted epoch: its time, and the types seen for it (late ones included)."""

    utc_time_s: float | None
    types: set[str]


def _number(text: str, lo: float, hi: float) -> float | None:
    if text == "":
        return None
    if text.lower() in _NOT_FINITE:
        raise _BadSentence("out_of_range")
    if not _NUMBER.match(text):
        raise _BadSentence("parse_error")
    value = float(text)
    if not lo <= value <= hi:
        raise _BadSentence("out_of_range")
    return value


def _integer(text: str, lo: int, hi: int) -> int | None:
    if text == "":
        return None
    if not text.isdigit():
        raise _BadSentence("parse_error")
    value = int(text)
    if not lo <= value <= hi:
        raise _BadSentence("out_of_range")
    return value


def _time_of_day(text: str) -> float | None:
    """hhmmss[.ss] → UTC seconds of day."""
    if text == "":
        return None
    match = _TIME.match(text)
    if not match:
        raise _BadSentence("parse_error")
    hours, minutes, seconds = int(match[1]), int(match[2]), float(match[3])
    if hours > 23 or minutes > 59 or seconds >= 61.0:
        raise _BadSentence("out_of_range")
    return hours * 3600.0 + minutes * 60.0 + seconds


def _date(text: str) -> date | None:
    """ddmmyy → date (years 2000-2099)."""
    if text == "":
        return None
    if len(text) != 6 or not text.isdigit():
        raise _BadSentence("parse_error")
    try:
        return date(2000 + int(text[4:6]), int(text[2:4]), int(text[0:2]))
    except ValueError:
        raise _BadSentence("out_of_range") from None


def _angle(value: str, hemisphere: str, positive: str, negative: str, limit_deg: float) -> float | None:
    """(d)ddmm.mmmm plus N/S or E/W → signed degrees."""
    if value == "" and hemisphere == "":
        return None
    match = _DDMM.match(value)
    if not match or hemisphere not in (positive, negative):
        raise _BadSentence("parse_error")
    minutes = float(match[2])
    degrees = int(match[1]) + minutes / 60.0
    if minutes >= 60.0 or degrees > limit_deg:
        raise _BadSentence("out_of_range")
    return degrees if hemisphere == positive else -degrees


def _fields(data: list[str], least: int, most: int) -> list[str]:
    if not least <= len(data) <= most:
        raise _BadSentence("parse_error")
    return data + [""] * (most - len(data))


def _position(time_s: float | None, f: list[str], valid: bool) -> tuple[float | None, float | None]:
    """Latitude and longitude from fields f[0:4]; a valid-flagged fix must have them and a time."""
    lat = _angle(f[0], f[1], "N", "S", 90.0)
    lon = _angle(f[2], f[3], "E", "W", 180.0)
    if valid and (time_s is None or lat is None or lon is None):
        raise _BadSentence("out_of_range")
    return lat, lon


def _decode_gga(data: list[str], raw: str) -> _Part:
    f = _fields(data, 14, 15)
    time_s = _time_of_day(f[0])
    quality = _integer(f[5], 0, 8)
    if quality is None:
        raise _BadSentence("parse_error")
    valid = quality in _USABLE_GGA_QUALITY
    lat, lon = _position(time_s, f[1:5], valid)
    return _Part("GGA", raw, time_s, valid=valid, lat_deg=lat, lon_deg=lon, fix_quality=quality,
                 satellites=_integer(f[6], 0, 99), hdop=_number(f[7], 0.0, 100.0),
                 altitude_m=_number(f[8], -10_000.0, 100_000.0))


def _decode_rmc(data: list[str], raw: str) -> _Part:
    f = _fields(data, 11, 13)
    time_s = _time_of_day(f[0])
    if f[1] not in ("A", "V") or f[11] not in ("", *"ADEFMNPRS"):
        raise _BadSentence("parse_error")
    valid = f[1] == "A" and (f[11] == "" or f[11] in _USABLE_MODES)
    lat, lon = _position(time_s, f[2:6], valid)
    knots = _number(f[6], 0.0, MAX_SPEED_MPS / KNOT_MPS)
    return _Part("RMC", raw, time_s, valid=valid, lat_deg=lat, lon_deg=lon,
                 speed_mps=None if knots is None else knots * KNOT_MPS,
                 course_deg=_number(f[7], 0.0, 360.0), utc_date=_date(f[8]))


def _decode_vtg(data: list[str], raw: str) -> _Part:
    f = _fields(data, 8, 9)
    if f[8] not in ("", *"ADEFMNPRS"):
        raise _BadSentence("parse_error")
    course = _number(f[0], 0.0, 360.0)
    knots = _number(f[4], 0.0, MAX_SPEED_MPS / KNOT_MPS)
    kmh = _number(f[6], 0.0, MAX_SPEED_MPS * 3.6)
    if f[8] not in ("", *_USABLE_MODES):
        return _Part("VTG", raw, None)
    if kmh is not None:
        return _Part("VTG", raw, None, speed_mps=kmh / 3.6, course_deg=course)
    return _Part("VTG", raw, None, speed_mps=None if knots is None else knots * KNOT_MPS,
                 course_deg=course)


def _decode_gns(data: list[str], raw: str) -> _Part:
    f = _fields(data, 12, 13)
    time_s = _time_of_day(f[0])
    if not _GNS_MODE.match(f[5]):
        raise _BadSentence("parse_error")
    valid = any(mode in _USABLE_MODES for mode in f[5])
    lat, lon = _position(time_s, f[1:5], valid)
    return _Part("GNS", raw, time_s, valid=valid, lat_deg=lat, lon_deg=lon, gns_mode=f[5],
                 satellites=_integer(f[6], 0, 99), hdop=_number(f[7], 0.0, 100.0),
                 altitude_m=_number(f[8], -10_000.0, 100_000.0))


_DECODERS: dict[str, Callable[[list[str], str], _Part]] = {
    "GGA": _decode_gga, "RMC": _decode_rmc, "VTG": _decode_vtg, "GNS": _decode_gns,
}


_T = TypeVar("_T")


def _pick(parts: Sequence[_Part], order: tuple[str, ...], get: Callable[[_Part], _T | None]) -> _T | None:
    """The first known value of ``get``, trying the parts' types in ``order``."""
    for kind in order:
        for part in parts:
            value = get(part)
            if part.kind == kind and value is not None:
                return value
    return None


def _merge(pending: _Pending, utc_time_s: float) -> GpsEpoch:
    parts = pending.parts
    flags = [p.valid for p in parts if p.valid is not None]
    lat = _pick(parts, ("GGA", "RMC", "GNS"), lambda p: p.lat_deg)
    lon = _pick(parts, ("GGA", "RMC", "GNS"), lambda p: p.lon_deg)
    # A source that says "no fix" wins over one that says "fix": unavailable is the safe side.
    valid = bool(flags) and all(flags) and lat is not None and lon is not None
    speed = _pick(parts, ("RMC", "VTG"), lambda p: p.speed_mps)
    course = _pick(parts, ("RMC", "VTG"), lambda p: p.course_deg)
    return GpsEpoch(
        utc_time_s=utc_time_s,
        utc_date=_pick(parts, ("RMC",), lambda p: p.utc_date),
        valid=valid,
        lat_deg=lat if valid else None,
        lon_deg=lon if valid else None,
        speed_mps=speed if valid else None,
        course_deg=course if valid else None,
        satellites=_pick(parts, ("GGA", "GNS"), lambda p: p.satellites),
        hdop=_pick(parts, ("GGA", "GNS"), lambda p: p.hdop),
        fix_quality=_pick(parts, ("GGA",), lambda p: p.fix_quality),
        sentence_types=tuple(dict.fromkeys(p.kind for p in parts)),
        receive_s=pending.receive_s,
        raw_lines=tuple(p.raw for p in parts),
        altitude_m=_pick(parts, ("GGA", "GNS"), lambda p: p.altitude_m),
        gns_mode=_pick(parts, ("GNS",), lambda p: p.gns_mode),
    )


def _same_time(a: float | None, b: float | None) -> bool:
    return a is not None and b is not None and abs(a - b) < 5e-4


class NmeaReader:
    """Turns a byte stream from a GPS receiver into ``GpsEpoch`` records.

    An epoch is complete when (1) it holds every type of the learnt per-epoch set, (2) a
    sentence with another UTC time (or a second untimed sentence of a type it already has)
    arrives, or (3) no sentence arrived for ``epoch_timeout_s`` (checked by ``flush`` and
    before each sentence). The set is learnt once ``learn_epochs`` consecutive epochs agree.
    """

    def __init__(self, config: NmeaConfig | None = None) -> None:
        self.config = config if config is not None else NmeaConfig()
        self.stats = NmeaStats()
        self._line = bytearray()
        self._in_sentence = False
        self._skipping = False
        self._pending: _Pending | None = None
        self._previous: _Closed | None = None
        self._observed: deque[frozenset[str]] = deque(maxlen=self.config.learn_epochs)
        self._learnt: frozenset[str] | None = None
        self._last_time_s: float | None = None
        self._intervals: deque[float] = deque(maxlen=RATE_WINDOW)

    @property
    def learnt_types(self) -> frozenset[str] | None:
        """The sentence types the receiver sends per epoch, once learnt."""
        return self._learnt

    @property
    def epoch_open(self) -> bool:
        """An epoch has sentences but is not complete yet (``flush`` may complete it)."""
        return self._pending is not None

    @property
    def buffered_bytes(self) -> int:
        """Bytes held for a sentence not yet ended; never more than ``max_line_chars``."""
        return len(self._line)

    @property
    def rate_hz(self) -> float | None:
        """Epoch rate (Hz) from the median interval of recent epochs' UTC times; None before two."""
        if not self._intervals:
            return None
        return round(1.0 / statistics.median(self._intervals), 3)

    def feed(self, data: bytes, receive_s: float) -> list[GpsEpoch]:
        """Take bytes as received at ``receive_s`` (s, the caller's clock); return completed epochs."""
        out: list[GpsEpoch] = []
        self._frame(bytes(data), lambda text, by_newline: self._handle_line(text, by_newline, receive_s, out))
        return out

    def flush(self, now_s: float) -> list[GpsEpoch]:
        """Complete the pending epoch if no sentence arrived for ``epoch_timeout_s`` before ``now_s``."""
        out: list[GpsEpoch] = []
        self._expire(now_s, out)
        return out

    def link_lost(self) -> list[GpsEpoch]:
        """The byte stream was cut (device gone, connection lost); the next bytes start a new one.

        The sentence in progress is dropped (counted as ``truncated``), so it cannot be glued
        to the first bytes of the new stream, and the pending epoch is completed and returned.
        """
        if self._in_sentence and not self._skipping:
            self._count_bad("truncated", self._line.decode("ascii"))
        self._line.clear()
        self._in_sentence = False
        self._skipping = False
        out: list[GpsEpoch] = []
        self._close(out)
        return out

    def _frame(self, data: bytes, on_line: Callable[[str, bool], None]) -> None:
        """Split bytes into sentences: ``on_line(text, ended by a line ending rather than a '$')``."""
        pos, end = 0, len(data)
        while pos < end:
            if not self._in_sentence:
                start = data.find(b"$", pos)
                stop = end if start < 0 else start
                self.stats.garbage_bytes += len(data[pos:stop].translate(None, _BLANKS))
                if start < 0:
                    break
                self._begin_sentence()
                pos = start + 1
                continue
            special = _NOT_TEXT.search(data, pos)
            run_end = end if special is None else special.start()
            self._take(data[pos:run_end])
            pos = run_end
            if pos == end:
                break
            byte = data[pos]
            pos += 1
            if byte in (_CR, _LF):
                self._end_line(on_line, by_newline=True)
                self._in_sentence = False
            elif byte == _DOLLAR:
                self._end_line(on_line, by_newline=False)
                self._begin_sentence()
            else:
                self._abort_on_binary()

    def _begin_sentence(self) -> None:
        self._line = bytearray(b"$")
        self._in_sentence = True
        self._skipping = False

    def _take(self, run: bytes) -> None:
        if self._skipping:
            return
        if len(self._line) + len(run) > self.config.max_line_chars:
            self._count_bad("overlong", (self._line + run).decode("ascii"))
            self._skipping = True
            self._line.clear()
            return
        self._line += run

    def _end_line(self, on_line: Callable[[str, bool], None], by_newline: bool) -> None:
        text = None if self._skipping else self._line.decode("ascii").rstrip()
        self._skipping = False
        self._line.clear()
        if text is not None:
            on_line(text, by_newline)

    def _abort_on_binary(self) -> None:
        """A non-text byte inside a sentence: the 'sentence' was binary data, or got cut by it."""
        text = self._line.decode("ascii")
        if not self._skipping and _LOOKS_LIKE_ADDRESS.match(text):
            self._count_bad("truncated", text)
            self.stats.garbage_bytes += 1
        else:
            self.stats.garbage_bytes += 1 + (0 if self._skipping else len(text))
        self._line.clear()
        self._in_sentence = False
        self._skipping = False

    def _count_bad(self, kind: str, text: str) -> None:
        self.stats.bad_by_kind[kind] += 1
        self.stats.examples.setdefault(kind, text[: self.config.max_line_chars])

    def _parse(self, text: str, by_newline: bool) -> tuple[str, str, list[str]]:
        """(type, talker, fields) of a sentence, e.g. ("GGA", "GN", [...]) or ("PUBX", "", [...])."""
        if not by_newline and not _CHECKSUM_TAIL.search(text):
            raise _BadSentence("truncated")
        if self.config.require_checksum and "*" not in text:
            raise _BadSentence("no_checksum")
        try:
            message = pynmea2.parse(text, check=self.config.require_checksum)
        except pynmea2.ChecksumError:
            raise _BadSentence("checksum_error") from None
        except pynmea2.SentenceTypeError:
            raise _BadSentence("unknown_type") from None
        # pynmea2's proprietary constructors index into the fields: short ones raise IndexError.
        except (pynmea2.ParseError, ValueError, AttributeError, IndexError, KeyError):
            raise _BadSentence("parse_error") from None
        if isinstance(message, pynmea2.TalkerSentence):
            return str(message.sentence_type), str(message.talker), list(message.data)
        if isinstance(message, pynmea2.ProprietarySentence):
            return "P" + str(message.manufacturer), "", list(message.data)
        return "QUERY", str(message.talker), []

    def _handle_line(self, text: str, by_newline: bool, receive_s: float, out: list[GpsEpoch]) -> None:
        self._expire(receive_s, out)
        try:
            name, talker, data = self._parse(text, by_newline)
            part = _DECODERS[name](data, text) if name in USED_TYPES and talker in TALKERS else None
        except _BadSentence as bad:
            self._count_bad(bad.kind, text)
            return
        counts = self.stats.sentences
        key = name if name in counts or len(counts) < MAX_SENTENCE_NAMES else OTHER_SENTENCES
        counts[key] = counts.get(key, 0) + 1
        if self._pending is not None:
            self._pending.activity_s = receive_s
        if part is not None:
            self._add(part, receive_s, out)

    def _add(self, part: _Part, receive_s: float, out: list[GpsEpoch]) -> None:
        pending, time_s = self._pending, part.utc_time_s
        if time_s is None:
            if pending is not None and part.kind in pending.types:
                self._close(out)
                pending = None
        elif self._previous is not None and _same_time(time_s, self._previous.utc_time_s) and not (
                pending is not None and _same_time(time_s, pending.utc_time_s)):
            self.stats.late_sentences += 1
            self._previous.types.add(part.kind)
            return
        elif pending is not None and pending.utc_time_s is None:
            pending.utc_time_s = time_s
        elif pending is not None and not _same_time(time_s, pending.utc_time_s):
            self._close(out)
            pending = None
        if pending is None:
            pending = self._open(time_s, receive_s)
        pending.parts.append(part)
        pending.receive_s = receive_s
        learnt = self._learnt
        if (learnt is not None and learnt <= pending.types) or len(pending.parts) >= MAX_PARTS_PER_EPOCH:
            self._close(out)

    def _open(self, time_s: float | None, receive_s: float) -> _Pending:
        if self._previous is not None:
            self._observed.append(frozenset(self._previous.types))
            if len(self._observed) == self.config.learn_epochs and len(set(self._observed)) == 1:
                self._learnt = self._observed[0]
        self._pending = _Pending(time_s, activity_s=receive_s)
        return self._pending

    def _close(self, out: list[GpsEpoch]) -> None:
        pending = self._pending
        if pending is None:
            return
        self._pending = None
        self._previous = _Closed(pending.utc_time_s, pending.types)
        if pending.utc_time_s is None:
            self.stats.untimed_epochs += 1
            return
        epoch = _merge(pending, pending.utc_time_s)
        self._note_rate(epoch.utc_time_s)
        self.stats.epochs += 1
        self.stats.valid_fixes += int(epoch.valid)
        out.append(epoch)

    def _expire(self, now_s: float, out: list[GpsEpoch]) -> None:
        if self._pending is not None and now_s - self._pending.activity_s > self.config.epoch_timeout_s:
            self._close(out)

    def _note_rate(self, time_s: float) -> None:
        if self._last_time_s is not None:
            interval = (time_s - self._last_time_s) % SECONDS_PER_DAY
            if 0.0 < interval < 60.0:
                self._intervals.append(interval)
        self._last_time_s = time_s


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
               talker: str = "GP", minute_decimals: int = 6) -> str:
    """A GGA sentence with CRLF; quality 1 if ``fix_valid`` else 0; altitude in metres."""
    _check_talker(talker)
    if not 0 <= satellites <= 99:
        raise ValueError(f"satellites must be 0-99, got {satellites}")
    utc = _utc_centiseconds(utc)
    body = (f"{talker}GGA,{_hhmmss(utc)},{_ddmm(lat_deg, 2, 'NS', minute_decimals)},"
            f"{_ddmm(lon_deg, 3, 'EW', minute_decimals)},{1 if fix_valid else 0},{satellites:02d},"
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
