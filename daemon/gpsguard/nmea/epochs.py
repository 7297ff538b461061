"""NMEA epochs: the sentences of one receiver fix merged into a ``GpsEpoch``.

``NmeaReader`` is the streaming reader: raw serial bytes in (cut into sentences by
``framing``, each parsed by ``sentences``), one merged epoch per fix out. Pure: no I/O and
no clock. Receive times come in with the bytes (``feed``) and the current time with
``flush``. Bad input (binary garbage, bad checksums, absurd values, ...) is counted by kind
in ``NmeaReader.stats`` and dropped; the sentences around it still count. The rules are
written out in docs/gps-input.md.
"""

from __future__ import annotations

import statistics
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import date
from typing import TypeVar

from gpsguard.nmea.framing import SentenceFramer
from gpsguard.nmea.sentences import BAD_KINDS, BadSentence, Part, decode, parse

MAX_SENTENCE_NAMES = 64
"""Distinct names kept in ``NmeaStats.sentences``; more (a stream of made-up proprietary
names, each with a valid checksum) are counted under ``OTHER_SENTENCES``, so memory stays bounded."""
OTHER_SENTENCES = "other"
MAX_PARTS_PER_EPOCH = 16
"""Bounds one epoch (a receiver stuck on one UTC time must not grow it without limit)."""
RATE_WINDOW = 25
"""Epoch intervals the rate estimate takes its median over."""
SECONDS_PER_DAY = 86400.0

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
    """One receiver fix, merged from the GGA/RMC/VTG/GNS/GST sentences sharing its UTC time."""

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
    lat_sigma_m: float | None = None
    """The receiver's own σ of its latitude error (m, GST); None without GST."""
    lon_sigma_m: float | None = None
    """The receiver's own σ of its longitude error (m, GST); None without GST."""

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


@dataclass
class _Pending:
    utc_time_s: float | None
    activity_s: float
    """Receive time of the last sentence of any type (s), for the timeout."""
    receive_s: float = 0.0
    parts: list[Part] = field(default_factory=list)

    @property
    def types(self) -> set[str]:
        return {p.kind for p in self.parts}


@dataclass
class _Closed:
    """The last emitted epoch: its time, and the types seen for it (late ones included)."""

    utc_time_s: float | None
    types: set[str]


_T = TypeVar("_T")


def _pick(parts: Sequence[Part], order: tuple[str, ...], get: Callable[[Part], _T | None]) -> _T | None:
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
        lat_sigma_m=_pick(parts, ("GST",), lambda p: p.lat_sigma_m) if valid else None,
        lon_sigma_m=_pick(parts, ("GST",), lambda p: p.lon_sigma_m) if valid else None,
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
        self._framer = SentenceFramer(self.config.max_line_chars, self._count_bad,
                                      self._count_garbage)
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
        return self._framer.buffered_bytes

    @property
    def rate_hz(self) -> float | None:
        """Epoch rate (Hz) from the median interval of recent epochs' UTC times; None before two."""
        if not self._intervals:
            return None
        return round(1.0 / statistics.median(self._intervals), 3)

    def feed(self, data: bytes, receive_s: float) -> list[GpsEpoch]:
        """Take bytes as received at ``receive_s`` (s, the caller's clock); return completed epochs."""
        out: list[GpsEpoch] = []
        self._framer.feed(bytes(data),
                          lambda text, by_newline: self._handle_line(text, by_newline, receive_s, out))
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
        self._framer.cut()
        out: list[GpsEpoch] = []
        self._close(out)
        return out

    def _count_bad(self, kind: str, text: str) -> None:
        self.stats.bad_by_kind[kind] += 1
        self.stats.examples.setdefault(kind, text[: self.config.max_line_chars])

    def _count_garbage(self, count: int) -> None:
        self.stats.garbage_bytes += count

    def _handle_line(self, text: str, by_newline: bool, receive_s: float, out: list[GpsEpoch]) -> None:
        self._expire(receive_s, out)
        try:
            name, talker, data = parse(text, by_newline, self.config.require_checksum)
            part = decode(name, talker, data, text)
        except BadSentence as bad:
            self._count_bad(bad.kind, text)
            return
        counts = self.stats.sentences
        key = name if name in counts or len(counts) < MAX_SENTENCE_NAMES else OTHER_SENTENCES
        counts[key] = counts.get(key, 0) + 1
        if self._pending is not None:
            self._pending.activity_s = receive_s
        if part is not None:
            self._add(part, receive_s, out)

    def _add(self, part: Part, receive_s: float, out: list[GpsEpoch]) -> None:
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
