"""Clocks the daemon is given: the system's, or a scaled one for faster-than-real-time runs."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    rate: float
    """Clock seconds per real second (1.0 for the system clock)."""

    def monotonic(self) -> float: ...

    def wall(self) -> float:
        """Wall-clock time, for labelling records only — never for intervals."""
        ...


class SystemClock:
    rate = 1.0

    def monotonic(self) -> float:
        return time.monotonic()

    def wall(self) -> float:
        return time.time()


class ScaledClock:
    """Runs ``rate`` times faster than real time from ``start_s`` (used by the demo)."""

    def __init__(self, start_s: float, rate: float) -> None:
        self.rate = rate
        self._start_s = start_s
        self._real0 = time.monotonic()
        self._wall0 = time.time()

    def monotonic(self) -> float:
        return self._start_s + (time.monotonic() - self._real0) * self.rate

    def wall(self) -> float:
        return self._wall0 + (time.monotonic() - self._real0) * self.rate
