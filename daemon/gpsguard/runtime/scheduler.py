"""Periodic work on absolute deadlines of the daemon clock, with a lag counter.

As openpilot's ``Ratekeeper``: each timer's next deadline is its last one plus its period,
never "now plus the period", so the rate does not drift with the time the work takes; a
loop that fell more than a period behind skips ahead and counts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Schedule:
    """The daemon's periods, in daemon-clock seconds."""

    status_period_s: float = 1.0
    alert_period_s: float = 0.1
    watchdog_period_s: float | None = None
    nmea_flush_s: float = 0.05
    state_period_s: float = 60.0
    """How often the adaptive state is saved (a restart loses at most this much learning)."""


class Timer:
    """One periodic job: due from ``next_s`` on; stopped (``next_s`` inf) until started."""

    def __init__(self, scheduler: Scheduler, period_s: float) -> None:
        self.scheduler = scheduler
        self.period_s = period_s
        self.next_s = math.inf

    @property
    def running(self) -> bool:
        return self.next_s != math.inf

    def due(self, now_s: float) -> bool:
        return now_s >= self.next_s

    def start(self, at_s: float) -> None:
        self.next_s = at_s

    def stop(self) -> None:
        self.next_s = math.inf

    def advance(self, now_s: float) -> None:
        """The job ran: its next deadline, one period on; a lag past it skips ahead."""
        self.next_s += self.period_s
        if self.next_s < now_s:
            self.scheduler.lag += 1
            self.next_s = now_s + self.period_s


class Scheduler:
    """The timers of one loop, and when the next of them is due."""

    def __init__(self) -> None:
        self.lag = 0
        """Deadlines missed by more than one period."""
        self._timers: list[Timer] = []

    def timer(self, period_s: float) -> Timer:
        timer = Timer(self, period_s)
        self._timers.append(timer)
        return timer

    def next_s(self) -> float:
        """The earliest deadline (inf while no timer runs)."""
        return min((t.next_s for t in self._timers), default=math.inf)
