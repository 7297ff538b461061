"""The fault log's writer: JSON-lines records appended to ``faults.jsonl``, rotated by size.

Each record is fsync'd before ``write`` returns, so a power cut loses at most the record
being written. A failed write (disk full) never raises: it is counted, logged once, and
the next write tries again. The record schema is in docs/fault-log.md.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gpsguard.faultlog import files
from gpsguard.faultlog.records import encode_record

LOG_NAME = "faults.jsonl"
SETTLE_S = 10.0
"""Seconds of successful writes after the last failure before an outage is over."""

logger = logging.getLogger(__name__)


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
        files.make_dir(self.directory)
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
                files.write_all(fd, line)
                os.fsync(fd)
            except OSError:
                _truncate_quietly(fd, size)
                raise
        finally:
            if fd >= 0:
                os.close(fd)

    def _open(self) -> int:
        fd = os.open(self.path, os.O_RDWR | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, files.FILE_MODE)
        if os.fstat(fd).st_size == 0:
            os.fchmod(fd, files.FILE_MODE)  # whatever the umask
        return fd

    def _rotate(self) -> None:
        for i in range(self.backups - 1, 0, -1):
            older = self.directory / f"{LOG_NAME}.{i}"
            if older.exists():
                os.replace(older, self.directory / f"{LOG_NAME}.{i + 1}")
        os.replace(self.path, self.directory / f"{LOG_NAME}.1")
        files.fsync_dir(self.directory)


def _truncate_quietly(fd: int, size: int) -> None:
    """Drop a partly written line so the file stays whole lines (shrinking needs no space)."""
    try:
        os.ftruncate(fd, size)
    except OSError as exc:
        logger.debug("fault log: could not drop a partial line: %s", exc)
