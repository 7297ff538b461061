"""Every GPS fix placed on its 0.1 s epoch: one rule for the daemon and the offline tools.

The grid is anchored at the stream's first fix (the daemon: the first after each restart)
and runs on the fix times themselves (the receiver's UTC, or a logger's receive times),
each taken at NMEA's resolution (``STAMP_S``): the daemon only ever sees a fix's time as its
NMEA sentence stamps it, so the offline tools, given a logger's finer times, round them the
same way and place every fix where the daemon places it. (Nearest-epoch placement is not
continuous: a receive time 52 ms past an epoch belongs to the next one, its stamp 50 ms
past it, half-way, to this one; the CAN windows and all that follows would differ.)
A fix belongs to the epoch nearest to its stamp (|offset| ≤ 50 ms; a fix exactly half-way
goes to the earlier one). Fixes are placed in the order they arrive, so the rule is causal:

- a fix at the same time as the one before it is dropped as ``repeated``, one before it as
  ``out-of-order`` (the daemon restarts instead on a jump back of more than its limit);
- a fix landing on an epoch already placed is ``decimated`` (a receiver faster than 10 Hz
  gives one fix per epoch); so is one early for its epoch while the receiver's recent
  interval says a nearer fix is still to come (its median interval is shorter than twice
  the offset), so a 20 Hz or 100 Hz receiver's epoch gets the fix nearest to it;
- every other fix is placed. Its position is moved to the epoch's time along the GPS's own
  velocity from the previous placed fix (``at_epoch``), so a spoofed track is moved with
  itself and the sensors never correct the GPS. A fix within ``AS_IS_S`` of its epoch, or
  with no previous placed fix in the last ``MAX_BASE_S``, is used as it is.

Everything is counted (``PlacementCounts``): nothing is dropped in silence.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum
from statistics import median

EPOCH_S = 0.1
STAMP_S = 0.01
"""NMEA's time resolution (hhmmss.ss): fix times are placed as whole stamps of this."""
STAMPS_PER_EPOCH = 10
HALF_EPOCH_STAMPS = STAMPS_PER_EPOCH // 2
AS_IS_S = 1e-3
"""A fix this close to its epoch is used as it is."""
MAX_BASE_S = 3.0
"""A previous placed fix older than this gives no velocity to move a fix along."""
RECENT_INTERVALS = 5
"""The receiver's interval is the median of this many recent ones."""


class Drop(Enum):
    """Why a fix was not placed."""

    REPEATED = "repeated"
    OUT_OF_ORDER = "out-of-order"
    DECIMATED = "decimated"


@dataclass(frozen=True)
class Placement:
    """Where one fix went."""

    epoch: int
    """Its epoch: 0.1 s steps since the anchor (the anchor itself is 0)."""
    offset_s: float
    """The fix's time minus its epoch's time (s)."""
    steps: int
    """Epochs since the previous placed fix (0 for an anchor)."""
    drop: Drop | None = None
    restart: bool = False
    """The grid was anchored afresh at this fix (the first one, or after a restart)."""

    @property
    def placed(self) -> bool:
        return self.drop is None


@dataclass
class PlacementCounts:
    """Fixes seen by one ``EpochPlacer``, by what happened to them."""

    placed: int = 0
    repeated: int = 0
    out_of_order: int = 0
    decimated: int = 0
    restarts: int = 0
    """Placed fixes at which the grid was anchored afresh after a gap or a clock jump."""
    jumps_back: int = 0
    """Of the restarts: the fix time jumped back by more than the restart limit."""

    @property
    def read(self) -> int:
        return self.placed + self.repeated + self.out_of_order + self.decimated

    def dropped(self) -> dict[str, int]:
        """Fixes not placed, by reason (``Drop`` values)."""
        return {Drop.REPEATED.value: self.repeated, Drop.OUT_OF_ORDER.value: self.out_of_order,
                Drop.DECIMATED.value: self.decimated}


class EpochPlacer:
    """Places fix times on the grid, one at a time, in arrival order (the module docstring).

    ``restart_after_steps``: a fix more than this many epochs after the previous placed one,
    or this many epochs' time before the previous fix, anchors the grid afresh (the daemon,
    whose monitor starts over after a GPS gap); None: one grid for the whole stream."""

    def __init__(self, restart_after_steps: int | None = None) -> None:
        self.restart_after_steps = restart_after_steps
        self.counts = PlacementCounts()
        self._anchor_stamp: int | None = None
        self._last_stamp = 0
        self._last_epoch = 0
        self._intervals: deque[float] = deque(maxlen=RECENT_INTERVALS)

    def restart(self) -> None:
        """Anchor the grid at the next fix (counted as a restart when it is placed)."""
        self._anchor_stamp = None

    def place(self, t_s: float) -> Placement:
        """Place one fix at time ``t_s`` (s), as its NMEA stamp (``stamp``)."""
        t = stamp(t_s)
        if self._anchor_stamp is None:
            return self._anchor(t, restart=self.counts.placed > 0)
        elapsed = (t - self._last_stamp) * STAMP_S
        limit = self.restart_after_steps
        if limit is not None and elapsed < -limit * EPOCH_S:
            # a receiver reset, a spoofer: waiting for the time to pass the old one again
            # would blind the detector for that long
            self.counts.jumps_back += 1
            self._intervals.clear()
            return self._anchor(t, restart=True)
        if elapsed == 0.0:
            self.counts.repeated += 1
            return Placement(self._last_epoch, math.nan, 0, Drop.REPEATED)
        if elapsed < 0.0:
            self.counts.out_of_order += 1
            return Placement(self._last_epoch, math.nan, 0, Drop.OUT_OF_ORDER)
        since = t - self._anchor_stamp
        # the nearest epoch, the earlier one when half-way: ceil((since - half) / per_epoch)
        epoch = -((HALF_EPOCH_STAMPS - since) // STAMPS_PER_EPOCH)
        offset = (since - epoch * STAMPS_PER_EPOCH) * STAMP_S
        steps = epoch - self._last_epoch
        interval = median(self._intervals) if self._intervals else math.inf
        self._intervals.append(elapsed)
        self._last_stamp = t
        if limit is not None and steps > limit:
            self._intervals.clear()
            return self._anchor(t, restart=True)
        if steps <= 0 or (offset < -AS_IS_S and interval < -2.0 * offset):
            self.counts.decimated += 1
            return Placement(epoch, offset, steps, Drop.DECIMATED)
        self._last_epoch = epoch
        self.counts.placed += 1
        return Placement(epoch, offset, steps)

    def _anchor(self, t: int, restart: bool) -> Placement:
        self._anchor_stamp = self._last_stamp = t
        self._last_epoch = 0
        self.counts.placed += 1
        self.counts.restarts += restart
        return Placement(0, 0.0, 0, None, restart)


def stamp(t_s: float) -> int:
    """A time (s) as the whole ``STAMP_S`` an NMEA sentence stamps it with (nearest, half
    to even, as the replayer writes it)."""
    return round(t_s / STAMP_S)


def stamp_time_s(t_s: float) -> float:
    """A time (s) at its NMEA stamp, in seconds: a time already on a stamp comes back
    unchanged (the offline tools' epoch grid starts at the first fix's stamp)."""
    return round(t_s, 2)


class EpochMover:
    """Moves placed fixes to their epochs' times along the GPS's own velocity: the previous
    placed fix's raw position and time and this one's (the module docstring)."""

    def __init__(self) -> None:
        self._previous: tuple[float, float, float] | None = None

    def forget(self) -> None:
        """No velocity across this point (a new local frame, a reopened GPS link)."""
        self._previous = None

    def at_epoch(self, t_s: float, offset_s: float, east_m: float,
                 north_m: float) -> tuple[float, float]:
        """The position (m) of a fix at ``t_s`` placed ``offset_s`` after its epoch, moved
        to the epoch; call for every placed fix that has a position, in order."""
        previous, self._previous = self._previous, (t_s, east_m, north_m)
        if previous is None or abs(offset_s) <= AS_IS_S:
            return east_m, north_m
        t0, e0, n0 = previous
        interval = t_s - t0
        if not 0.0 < interval <= MAX_BASE_S:
            return east_m, north_m
        scale = -offset_s / interval
        return east_m + (east_m - e0) * scale, north_m + (north_m - n0) * scale
