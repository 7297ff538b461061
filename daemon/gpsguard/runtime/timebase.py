"""Putting CAN frames and GPS epochs on the daemon's one clock (monotonic seconds).

Frame timestamps come from the bus (SocketCAN stamps frames with the wall clock), GPS
epochs carry UTC time of day. Each is mapped onto the daemon's clock by an offset that is
the smallest (receive time − source time) seen over a sliding window: the smallest delay
is the closest to the true one, so jitter in delivery does not move the mapping. A jump
of the source clock (a wall-clock change, a leap second, a receiver restart) shows up as
an offset far from the estimate and restarts it, so no interval is ever taken from a
clock that jumped. An offset far *below* the estimate can only be a jump and restarts at
once, and so does a source time that went backwards by more than ``jump_s`` (a late
delivery never makes the source run backwards); any other offset far above is usually a
late delivery (a busy machine), so it restarts only when it persists for ``persist``
observations in a row.
"""

from __future__ import annotations

from collections import deque

DAY_S = 86_400.0


class SlidingMin:
    """The smallest of the last ``window`` values appended, in O(1) per value (a monotonic
    deque of (index, value): CAN frames arrive at 200 Hz, a ``min`` over the window each
    time would be 200 comparisons per frame)."""

    def __init__(self, window: int) -> None:
        self.window = window
        self._n = 0
        self._candidates: deque[tuple[int, float]] = deque()

    def __len__(self) -> int:
        return min(self._n, self.window)

    def append(self, value: float) -> None:
        candidates = self._candidates
        while candidates and candidates[-1][1] >= value:
            candidates.pop()
        candidates.append((self._n, value))
        self._n += 1
        if candidates[0][0] <= self._n - 1 - self.window:
            candidates.popleft()

    def extend(self, values: list[float]) -> None:
        for value in values:
            self.append(value)

    def clear(self) -> None:
        self._n = 0
        self._candidates.clear()

    def min(self) -> float:
        """The smallest value in the window (there must be one)."""
        return self._candidates[0][1]


class OffsetTracker:
    """Sliding-minimum estimate of ``receive − source`` for one time source."""

    def __init__(self, window: int = 2000, jump_s: float = 1.0, persist: int = 2000) -> None:
        """``window``: observations over which the offset is the smallest delay seen;
        ``persist``: late ones in a row that move it. The defaults are the CAN stamps': 10 s
        of two signals at 100 Hz. A starved process takes frames late for seconds; over a
        window of 200 (1 s) the offset took that lag in, and the speedometer seemed to lag
        the GPS (a "stop" alarm at a take-off in the bench VM). A clock step still re-maps at
        once; NTP's slew (at most 500 ppm) moves the stamps 5 ms in 10 s."""
        self.window = window
        self.jump_s = jump_s
        self.persist = persist
        self._recent = SlidingMin(window)
        self._late: list[float] = []
        self.offset_s: float | None = None
        self.resets = 0
        self._last_source_s: float | None = None

    def update(self, source_s: float, receive_s: float) -> float:
        """Fold in one observation; returns the source time mapped onto the receive clock."""
        observed = receive_s - source_s
        went_back = self._last_source_s is not None and source_s < self._last_source_s - self.jump_s
        self._last_source_s = source_s
        if self.offset_s is not None and (observed < self.offset_s - self.jump_s or went_back):
            self._restart()
        elif self.offset_s is not None and observed > self.offset_s + self.jump_s:
            self._late.append(observed)
            if len(self._late) < self.persist:
                return source_s + self.offset_s
            self._recent.clear()
            self._recent.extend(self._late)
            self._late.clear()
            self.resets += 1
            self.offset_s = self._recent.min()
            return source_s + self.offset_s
        self._late.clear()
        self._recent.append(observed)
        self.offset_s = self._recent.min()
        return source_s + self.offset_s

    def _restart(self) -> None:
        self._recent.clear()
        self._late.clear()
        self.resets += 1


class UtcTracker(OffsetTracker):
    """GPS UTC time of day → daemon clock, unwrapping midnight.

    A day with a leap second ends 23:59:60.x, so its midnight is one second later: the
    unwrapped time keeps counting the receiver's seconds through it without a step.
    """

    def __init__(self, window: int = 50, jump_s: float = 1.0, persist: int = 50) -> None:
        super().__init__(window, jump_s, persist)
        self._day_base = 0.0
        self._last_utc: float | None = None
        self._leap_second = False
        self.utc_s = 0.0
        """The last epoch's UTC time, unwrapped across midnights (seconds)."""

    def map(self, utc_time_of_day_s: float, receive_s: float) -> float:
        if self._last_utc is not None and utc_time_of_day_s < self._last_utc - DAY_S / 2:
            self._day_base += DAY_S + (1.0 if self._leap_second else 0.0)  # midnight
            self._leap_second = False
        if utc_time_of_day_s >= DAY_S:
            self._leap_second = True  # 23:59:60
        self._last_utc = utc_time_of_day_s
        self.utc_s = self._day_base + utc_time_of_day_s
        return self.update(self.utc_s, receive_s)
