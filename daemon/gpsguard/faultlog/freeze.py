"""Freeze frames: the raw CAN frames and NMEA lines around each onset.

``FreezeFrame`` keeps the last seconds of both and, once ``freeze_frame_s`` has passed
after an onset, writes the window around it as a candump log (``canplayer``,
``can.LogReader``) and a plain NMEA capture, ``freeze/<event_id>.log`` / ``.nmea``.
"""

from __future__ import annotations

import copy
import logging
from collections import deque
from pathlib import Path
from typing import Any

import can

from gpsguard.faultlog import files

FREEZE_DIR = "freeze"

logger = logging.getLogger(__name__)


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
            files.make_dir(self.directory)
            files.write_atomic(self.directory / f"{event_id}.log", lambda fh: self._write_can(fh, frames))
            files.write_atomic(self.directory / f"{event_id}.nmea", lambda fh: fh.writelines(lines))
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
