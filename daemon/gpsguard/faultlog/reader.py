"""The fault log's reader: every readable record, oldest first, grouped by event."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gpsguard.faultlog.freeze import FREEZE_DIR
from gpsguard.faultlog.writer import LOG_NAME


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
        values = [float(s) for s in scores
                  if isinstance(s, int | float) and not isinstance(s, bool) and math.isfinite(s)]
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


def freeze_files(event: Event, directory: Path) -> list[Path]:
    """The event's freeze-frame files as its onset names them (else ``freeze/<id>.*``);
    a listed file may be missing."""
    named = (event.onset or {}).get("freeze_frame")
    if isinstance(named, dict) and named:
        return [Path(directory) / value for _, value in sorted(named.items())
                if isinstance(value, str)]
    return sorted((Path(directory) / FREEZE_DIR).glob(f"{event.event_id}.*"))
