"""Loading HDD sessions from the command line into prepared drives."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

from gpsguard_tools import hdd
from gpsguard_tools.prepare import PreparedDrive, prepare_drive
from gpsguard_tools.progress import bar

log = logging.getLogger(__name__)


def load_prepared(paths: Sequence[str | Path], quiet: bool = False) -> list[PreparedDrive]:
    """Every session under ``paths``, read (HDD) and cut into epochs."""
    sessions = hdd.list_sessions(paths)
    prepared = []
    with bar(len(sessions), "reading sessions", "session", quiet) as progress:
        for path in sessions:
            drive, report = hdd.read_drive(path)
            log.info("%s: %s, lat/lng order %s", path.name, report.variant, report.latlon_order)
            prepared.append(prepare_drive(drive))
            progress.update(1)
    return prepared
