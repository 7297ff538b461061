"""The standstill checks' memory: where a standing car stopped, and its recent fixes."""

from __future__ import annotations

import math
from collections import deque

from gpsguard.core.verdict import GpsFix

MOTION_STEP_S = 0.1
"""The standstill motion check works on a fix per 0.1 s epoch ..."""
MOTION_MAX_STEP_S = 0.15
"""... and restarts when two fixes are further apart than this."""


class Standstill:
    """Where a standing car stopped: the mean of its first fixes after the speedometer read 0.

    A car whose speedometer reads 0 cannot drive off, so every later fix of the standstill
    must stay near that anchor; the mean of several fixes keeps the anchor's own noise low.
    The anchor must allow for the crawl at both ends of a standstill (the wheel-speed
    sensors read 0 below about 1 km/h), which a slow drive-off takes seconds to exceed; the
    motion check (``motion``) compares fixes only ``window`` apart, so it allows the crawl's
    speed, not its whole distance.
    """

    def __init__(self) -> None:
        self.n = 0
        self.east_sum = 0.0
        self.north_sum = 0.0
        self.recent: deque[GpsFix] = deque()

    def offset(self, fix: GpsFix, settle: int) -> float:
        if self.n < settle:
            self.n += 1
            self.east_sum += fix.east_m
            self.north_sum += fix.north_m
            return 0.0
        return math.hypot(fix.east_m - self.east_sum / self.n, fix.north_m - self.north_sum / self.n)

    def without_anchor(self) -> Standstill:
        """A standstill that keeps the recent fixes but forms its anchor again."""
        fresh = Standstill()
        fresh.recent = self.recent
        return fresh

    def motion(self, fix: GpsFix, window_s: float, fixes: int) -> float:
        """Distance (m) from the mean of the ``fixes`` fixes ``window_s`` before this one to
        the mean of the newest ``fixes``; 0 until there are enough consecutive 0.1 s fixes."""
        if self.recent and fix.t_s - self.recent[-1].t_s > MOTION_MAX_STEP_S:
            self.recent.clear()  # a fix went missing (or a slower receiver): start again
        self.recent.append(fix)
        lag = round(window_s / MOTION_STEP_S)
        if len(self.recent) > lag + fixes:
            self.recent.popleft()
        if len(self.recent) < lag + fixes:
            return 0.0
        newest = list(self.recent)[-fixes:]
        earlier = list(self.recent)[:fixes]
        east = sum(f.east_m for f in newest) - sum(f.east_m for f in earlier)
        north = sum(f.north_m for f in newest) - sum(f.north_m for f in earlier)
        return math.hypot(east, north) / fixes
