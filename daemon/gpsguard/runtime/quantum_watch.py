"""The receiver's position grid, measured from the daemon's first fixes and carried into the
error model (``core.quantum``), with a configured profile and with ``auto`` alike.

``QuantumWatch`` is fed every epoch. Once the fixes show ``MIN_DISTINCT`` distinct latitudes
and longitudes (what ``gpsguard.quantization`` needs to tell a grid; a standing car shows one)
it measures the grid the way the offline tools do over a session (``fixes_quantum``), once.
A grid the error model carries is handed to ``apply``, which swaps in the detector built with
it: the monitor starts afresh then (its heading is learnt again from the next fixes).

While the grid is not told but every position so far lies on a grid the error model would
carry (a car standing at the start on a 1e-4° grid shows one position; a full-precision
receiver leaves every such grid within a fix or two), the watch is *holding*: the daemon judges
none of those fixes, as ``auto`` judges none before its choice, for at most ``HOLD_S`` of
receiver time; after that the fixes are judged with the calibration as it is until the grid is
told.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable

from gpsguard.core.quantum import PositionQuantum
from gpsguard.nmea import SECONDS_PER_DAY, GpsEpoch
from gpsguard.quantization import (
    MIN_DISTINCT,
    PositionSteps,
    fixes_quantum,
    on_a_carried_grid,
    quantum_text,
)

log = logging.getLogger("gpsguard")

WATCHED_FIXES = 600
"""The newest fixes the grid is told from (ten minutes at 1 Hz): a car standing for hours
keeps no more than these."""
HOLD_S = 60.0
"""Longest the fixes are held unjudged while they look quantized but the grid is not told
(receiver time from the first fix): a car standing longer at the start is judged as it is."""


class QuantumWatch:
    """Measures the grid once from the first fixes that can tell it; ``apply`` carries it."""

    def __init__(self, apply: Callable[[PositionQuantum], None]) -> None:
        self.apply = apply
        self.steps: PositionSteps | None = None
        """The grid found (None: not told yet)."""
        self.quantum: PositionQuantum | None = None
        """What the error model carries of it (None: nothing, or not told yet)."""
        self._fixes: deque[tuple[float, float, float]] = deque(maxlen=WATCHED_FIXES)
        """(receiver time s, unwrapped over midnight; latitude; longitude)."""
        self._last_utc_s: float | None = None
        self.holding = False
        """The grid is not told, the fixes so far look quantized, within ``HOLD_S``."""
        self.held_epochs = 0
        """Epochs not judged while holding."""
        self._first_s: float | None = None

    @property
    def told(self) -> bool:
        return self.steps is not None

    def observe(self, epoch: GpsEpoch) -> PositionQuantum | None:
        """Take one epoch; the grid carried when this epoch told it (else None)."""
        if self.told or not epoch.has_position or epoch.lat_deg is None \
                or epoch.lon_deg is None:
            return None
        utc_s = epoch.utc_time_s
        t_s = utc_s if not self._fixes or self._last_utc_s is None else \
            self._fixes[-1][0] + (utc_s - self._last_utc_s) % SECONDS_PER_DAY
        self._last_utc_s = utc_s
        self._fixes.append((t_s, epoch.lat_deg, epoch.lon_deg))
        if self._first_s is None:
            self._first_s = t_s
        t, lat, lon = zip(*self._fixes, strict=True)
        if min(len(set(lat)), len(set(lon))) < MIN_DISTINCT:
            self.holding = (t_s - self._first_s <= HOLD_S) and on_a_carried_grid(lat, lon)
            self.held_epochs += self.holding
            return None
        self.holding = False
        self.steps, self.quantum = fixes_quantum(lat, lon, t)
        text = self.steps.text()
        if self.quantum is None:
            log.info("position grid from %d fixes: %s; not in the error model", len(t),
                     text if text is not None else "positions not quantized")
            return None
        log.info("position grid from %d fixes: %s; %s; the detector starts afresh with it; %d "
                 "epochs before it were not judged", len(t), text, quantum_text(self.quantum),
                 self.held_epochs)
        self.apply(self.quantum)
        return self.quantum

    def status_note(self) -> str | None:
        """What STATUS adds: the grid in the error model, or that it is being told (None:
        neither)."""
        if self.holding:
            return f"telling the position grid ({len(self._fixes)} fixes so far)"
        if self.quantum is None or self.steps is None:
            return None
        grids = [g for g in (self.steps.lat, self.steps.lon) if g is not None]
        name = max(grids, key=lambda g: g.step_deg).name if grids else "?"
        return f"positions in {name} steps, in the error model"
