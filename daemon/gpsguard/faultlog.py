"""The fault log engineers replay: JSON-lines records, rotated by size, and freeze frames.

``FaultLog`` appends one record per line to ``faults.jsonl``, fsync'd before ``write``
returns, so a power cut loses at most the record being written. A failed write (disk
full) never raises: it is counted, logged once, and the next write tries again.

``FreezeFrame`` keeps the last seconds of raw CAN frames and NMEA lines and, once
``freeze_frame_s`` has passed after an onset, writes the window around it as a candump
log (``canplayer``/``can.LogReader``) and a plain NMEA capture. The record schema is in
docs/fault-log.md.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import logging
import math
import numbers
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from gpsguard.config import CanConfig

LOG_NAME = "faults.jsonl"
FREEZE_DIR = "freeze"
FILE_MODE = 0o640
DIR_MODE = 0o750
SETTLE_S = 10.0
"""Seconds of successful writes after the last failure before an outage is over."""

logger = logging.getLogger(__name__)


def encode_record(record: dict[str, Any]) -> bytes:
    """One JSON line: sorted keys, ASCII only, NaN/inf as null, newline-terminated.

    JSON escapes quotes, newlines and control characters inside strings, so no value
    can end a line early or forge another record.
    """
    text = json.dumps(_json_safe(record), sort_keys=True, ensure_ascii=True, allow_nan=False)
    return text.encode("ascii") + b"\n"


def _json_safe(value: Any) -> Any:
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        number = float(value)
        return number if math.isfinite(number) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"fault record value {value!r} ({type(value).__name__}) is not JSON data")


def new_event_id(t_wall: float) -> str:
    """``20261213T221503Z-4120``: the UTC second of ``t_wall`` (epoch seconds), then its
    fraction in units of 100 µs. Sorts by time, and is unique because two onsets are at
    least one GPS epoch (≥ 50 ms) apart."""
    ticks = math.floor(t_wall * 10_000)
    second, fraction = divmod(ticks, 10_000)
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(second)) + f"-{fraction:04d}"


def utc_iso(t_wall: float) -> str:
    """ISO 8601 UTC with milliseconds, e.g. ``2026-12-13T22:15:03.412Z``."""
    ms = int(round(t_wall * 1000.0))
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(ms // 1000)) + f".{ms % 1000:03d}Z"


def file_identity(path: str | Path) -> dict[str, str]:
    """``{"path", "sha256"}`` of a file, for the record's ``calibration`` and ``can.dbc``."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 16), b""):
            digest.update(block)
    return {"path": str(path), "sha256": digest.hexdigest()}


def can_mapping(can_config: CanConfig) -> dict[str, Any]:
    """The record's ``can`` field: DBC identity and signal mapping, enough to decode a freeze frame."""
    speed, yaw = can_config.speed, can_config.yaw_rate
    return {"dbc": file_identity(can_config.dbc),
            "speed": {"message": speed.message, "signal": speed.signal, "unit": speed.unit},
            "yaw_rate": {"message": yaw.message, "signal": yaw.signal, "unit": yaw.unit,
                         "positive": yaw.positive}}


def write_all(fd: int, data: bytes) -> None:
    """``os.write`` until all of ``data`` is written (a write may be short)."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def make_dir(directory: Path) -> None:
    """Create ``directory`` and any missing parents with mode 0750, whatever the umask.

    A folder that already exists is left as it is: its owner (systemd's ``LogsDirectory=``,
    an administrator) chose its mode.
    """
    missing = []
    folder = Path(directory)
    while not folder.exists():
        missing.append(folder)
        folder = folder.parent
    for folder in reversed(missing):
        try:
            folder.mkdir(mode=DIR_MODE)
        except FileExistsError:
            continue
        os.chmod(folder, DIR_MODE)


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class FaultLog:
    """Append-only JSON-lines fault log in ``directory``, rotated at ``max_bytes``.

    ``faults.jsonl`` is the newest file, ``faults.jsonl.1`` … ``.<backups>`` the older ones.
    ``healthy`` is False while writes fail; ``lost`` counts the records lost so far.

    An outage (disk full, I/O errors) is said once: one error when it begins, and one
    warning with the number of records lost from the first write that succeeds ``settle_s``
    or more seconds of ``clock`` after the last failure. A disk hovering at full, where some records
    still fit and others do not, is one outage, not a line per record.
    """

    def __init__(self, directory: Path, max_bytes: int, backups: int,
                 clock: Callable[[], float] = time.monotonic, settle_s: float = SETTLE_S) -> None:
        if max_bytes <= 0 or backups < 1:
            raise ValueError("max_bytes must be positive and backups at least 1")
        self.directory = Path(directory)
        self.path = self.directory / LOG_NAME
        self.max_bytes = max_bytes
        self.backups = backups
        self.clock = clock
        self.settle_s = settle_s
        self.healthy = True
        self.lost = 0
        self._gap = 0
        self._outage: tuple[float, int] | None = None
        """(time of the last failure, records lost) while an outage is announced."""

    def write(self, record: dict[str, Any]) -> None:
        """Append ``record`` durably; never raises OSError (see ``healthy`` and ``lost``).

        The first record written after lost ones carries ``records_lost_before``.
        Raises TypeError for values that are not JSON data: that is a bug, not an I/O fault.
        """
        if self._gap:
            record = {**record, "records_lost_before": self._gap}
        line = encode_record(record)
        try:
            self._append(line)
        except OSError as exc:
            self.lost += 1
            self._gap += 1
            if self._outage is None:
                logger.error("fault log %s: write failed (%s); records are lost until it recovers",
                             self.path, os.strerror(exc.errno) if exc.errno else exc)
            self._outage = (self.clock(), (self._outage or (0.0, 0))[1] + 1)
            self.healthy = False
            return
        self.healthy = True
        self._gap = 0
        if self._outage is not None and self.clock() - self._outage[0] >= self.settle_s:
            logger.warning("fault log %s: writing again after %d lost records", self.path,
                           self._outage[1])
            self._outage = None

    def _append(self, line: bytes) -> None:
        make_dir(self.directory)
        fd = self._open()
        try:
            size = os.fstat(fd).st_size
            if size and size + len(line) > self.max_bytes:
                os.close(fd)
                fd = -1
                self._rotate()
                fd = self._open()
                size = 0
            if size and os.pread(fd, 1, size - 1) != b"\n":
                line = b"\n" + line  # a torn last line (power cut): end it, keep ours whole
            try:
                write_all(fd, line)
                os.fsync(fd)
            except OSError:
                _truncate_quietly(fd, size)
                raise
        finally:
            if fd >= 0:
                os.close(fd)

    def _open(self) -> int:
        fd = os.open(self.path, os.O_RDWR | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, FILE_MODE)
        if os.fstat(fd).st_size == 0:
            os.fchmod(fd, FILE_MODE)  # whatever the umask
        return fd

    def _rotate(self) -> None:
        for i in range(self.backups - 1, 0, -1):
            older = self.directory / f"{LOG_NAME}.{i}"
            if older.exists():
                os.replace(older, self.directory / f"{LOG_NAME}.{i + 1}")
        os.replace(self.path, self.directory / f"{LOG_NAME}.1")
        _fsync_dir(self.directory)


def _truncate_quietly(fd: int, size: int) -> None:
    """Drop a partly written line so the file stays whole lines (shrinking needs no space)."""
    try:
        os.ftruncate(fd, size)
    except OSError as exc:
        logger.debug("fault log: could not drop a partial line: %s", exc)


@dataclass
class LogContents:
    """Every readable record of a fault log, oldest first, and how many lines were not."""

    records: list[dict[str, Any]]
    unreadable: int


def log_files(directory: Path) -> list[Path]:
    """The log's files, oldest first: ``faults.jsonl.<n>`` … ``faults.jsonl.1``, ``faults.jsonl``."""
    numbered = [p for p in Path(directory).glob(f"{LOG_NAME}.*") if p.suffix[1:].isdigit()]
    files = sorted(numbered, key=lambda p: -int(p.suffix[1:]))
    current = Path(directory) / LOG_NAME
    return files + ([current] if current.exists() else [])


def read_log(directory: Path) -> LogContents:
    """Parse all records; a torn or foreign line is counted, not fatal."""
    records: list[dict[str, Any]] = []
    unreadable = 0
    for path in log_files(directory):
        with open(path, "rb") as fh:
            for raw in fh:
                try:
                    record = json.loads(raw)
                except ValueError:
                    unreadable += 1
                    continue
                if isinstance(record, dict):
                    records.append(record)
                else:
                    unreadable += 1
    return LogContents(records, unreadable)


@dataclass
class Event:
    """One event's records: the onset, the clear (None while open) and the samples."""

    event_id: str
    onset: dict[str, Any] | None = None
    clear: dict[str, Any] | None = None
    samples: list[dict[str, Any]] = field(default_factory=list)

    @property
    def max_score(self) -> float | None:
        scores = [r.get("score") for r in [self.onset, *self.samples] if r]
        scores.append(self.clear.get("max_score") if self.clear else None)
        values = [float(s) for s in scores if isinstance(s, int | float) and not isinstance(s, bool)]
        return max(values) if values else None


def group_events(records: list[dict[str, Any]]) -> dict[str, Event]:
    """Records by ``event_id`` in order of first appearance; records without one are skipped."""
    events: dict[str, Event] = {}
    for record in records:
        event_id = record.get("event_id")
        if not isinstance(event_id, str):
            continue
        event = events.setdefault(event_id, Event(event_id))
        kind = record.get("kind")
        if kind == "onset":
            event.onset = record
        elif kind == "clear":
            event.clear = record
        elif kind == "sample":
            event.samples.append(record)
    return events


def clean_nmea(line: str) -> str:
    """One NMEA line as received, CR/LF-terminated; other control and non-ASCII characters
    are written as ``\\xNN`` escapes so the capture stays one sentence per line."""
    body = line.rstrip("\r\n")
    out = [ch if 32 <= ord(ch) < 127 else f"\\x{ord(ch):02x}" for ch in body]
    return "".join(out) + "\r\n"


class FreezeFrame:
    """Raw CAN frames and NMEA lines around each onset, written as ``freeze/<event_id>.*``.

    Times are seconds on one clock the caller passes in (the daemon's monotonic clock, the
    one of the records' ``monotonic_s``); the candump log carries them as its timestamps.
    An onset may be judged up to ``lag_s`` after the newest data already seen, so that
    much more history is kept. Memory is bounded twice: by time (nothing older than the
    earliest window still needed) and by count (``max_frames``, ``max_lines``).
    ``max_total_bytes`` bounds the freeze folder on disk: the oldest events' files go first.
    """

    def __init__(self, directory: Path, freeze_frame_s: float, channel: str = "can0",
                 max_frames: int = 200_000, max_lines: int = 20_000,
                 max_total_bytes: int | None = 50_000_000, lag_s: float = 2.0) -> None:
        self.directory = Path(directory) / FREEZE_DIR
        self.freeze_frame_s = freeze_frame_s
        self.lag_s = lag_s
        self.channel = channel
        self.max_total_bytes = max_total_bytes
        self.healthy = True
        self.lost = 0
        self._frames: deque[tuple[float, can.Message]] = deque(maxlen=max_frames)
        self._lines: deque[tuple[float, str]] = deque(maxlen=max_lines)
        self._pending: list[tuple[str, float]] = []

    @property
    def enabled(self) -> bool:
        return self.freeze_frame_s > 0

    @property
    def buffered(self) -> tuple[int, int]:
        """(CAN frames, NMEA lines) held in memory now."""
        return len(self._frames), len(self._lines)

    def add_can(self, msg: can.Message, t: float) -> None:
        """Keep one received frame, seen at ``t`` seconds."""
        if self.enabled:
            self._frames.append((t, msg))
            self._trim(self._frames, t)

    def add_nmea(self, line: str, t: float) -> None:
        """Keep one raw NMEA line, received at ``t`` seconds."""
        if self.enabled:
            self._lines.append((t, line))
            self._trim(self._lines, t)

    def _trim(self, buffer: deque[Any], now: float) -> None:
        starts = [t0 for _, t0 in self._pending] + [now]
        horizon = min(starts) - self.freeze_frame_s - self.lag_s
        while buffer and buffer[0][0] < horizon:
            buffer.popleft()

    def trigger(self, event_id: str, t: float) -> dict[str, str]:
        """Mark an onset at ``t``; returns the record's ``freeze_frame`` (paths relative to
        the log folder), or ``{}`` when freeze frames are off."""
        if not self.enabled:
            return {}
        self._pending.append((event_id, t))
        return {"can": f"{FREEZE_DIR}/{event_id}.log", "nmea": f"{FREEZE_DIR}/{event_id}.nmea"}

    def poll(self, now: float) -> list[str]:
        """Write every freeze frame whose window has closed by ``now``; returns their ids."""
        due = [(e, t0) for e, t0 in self._pending if now >= t0 + self.freeze_frame_s]
        return self._write_due(due)

    def close(self) -> list[str]:
        """Write all pending freeze frames with what has been seen so far (at shutdown)."""
        return self._write_due(list(self._pending))

    def _write_due(self, due: list[tuple[str, float]]) -> list[str]:
        written = []
        for item in due:
            self._pending.remove(item)
            if self._write(*item):
                written.append(item[0])
        if written and self.max_total_bytes is not None:
            self._prune(keep=set(written))
        return written

    def _write(self, event_id: str, t0: float) -> bool:
        lo, hi = t0 - self.freeze_frame_s, t0 + self.freeze_frame_s
        window = sorted(((t, msg) for t, msg in self._frames if lo <= t <= hi), key=lambda x: x[0])
        frames = [_stamped(msg, t) for t, msg in window]
        lines = [clean_nmea(line) for t, line in sorted(
            ((t, line) for t, line in self._lines if lo <= t <= hi), key=lambda x: x[0])]
        try:
            make_dir(self.directory)
            _write_atomic(self.directory / f"{event_id}.log", lambda fh: self._write_can(fh, frames))
            _write_atomic(self.directory / f"{event_id}.nmea", lambda fh: fh.writelines(lines))
        except OSError as exc:
            self.lost += 1
            if self.healthy:
                logger.error("freeze frame %s: write failed (%s)", event_id, exc)
            self.healthy = False
            return False
        self.healthy = True
        return True

    def _write_can(self, fh: Any, frames: list[can.Message]) -> None:
        writer = can.CanutilsLogWriter(fh, channel=self.channel)
        for msg in frames:
            writer.on_message_received(msg)

    def _prune(self, keep: set[str]) -> None:
        groups: dict[str, list[Path]] = {}
        for path in self.directory.iterdir():
            groups.setdefault(path.name.split(".", 1)[0], []).append(path)
        total = sum(p.stat().st_size for paths in groups.values() for p in paths)
        for event_id in sorted(groups):
            if self.max_total_bytes is None or total <= self.max_total_bytes:
                break
            if event_id in keep:
                continue
            for path in groups[event_id]:
                total -= path.stat().st_size
                path.unlink()


def _stamped(msg: can.Message, t: float) -> can.Message:
    out = copy.copy(msg)
    out.timestamp = t
    return out


def _write_atomic(path: Path, fill: Any) -> None:
    """Write via ``<path>.tmp`` + fsync + rename, mode 0640: a reader never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, FILE_MODE)
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, "w", encoding="ascii", newline="") as fh:
            fill(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_dir(path.parent)
