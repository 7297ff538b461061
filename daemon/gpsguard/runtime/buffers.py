"""Ring buffers of recent CAN samples, sampled onto grid times on demand."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.align import interpolate_on_grid


class SignalBuffer:
    """The last ``capacity`` samples of one signal (time on the daemon clock, value in SI).

    Grid times between two samples are interpolated (``core.align``); grid times after
    the newest sample hold its value for up to ``stale_after_s`` — the GPS epoch usually
    arrives a few ms after the last CAN frame before it — and are invalid beyond that.
    """

    def __init__(self, stale_after_s: float, capacity: int = 8192) -> None:
        self.stale_after_s = stale_after_s
        self._t = np.zeros(capacity)
        self._v = np.zeros(capacity)
        self._n = 0
        self._capacity = capacity
        self.out_of_order = 0

    def append(self, t_s: float, value: float) -> bool:
        """Add a sample; a sample older than the newest is counted and dropped."""
        if self._n and t_s <= self._t[self._n - 1]:
            self.out_of_order += 1
            return False
        if self._n == self._capacity:
            keep = self._capacity // 2
            self._t[:keep] = self._t[self._n - keep:self._n]
            self._v[:keep] = self._v[self._n - keep:self._n]
            self._n = keep
        self._t[self._n] = t_s
        self._v[self._n] = value
        self._n += 1
        return True

    @property
    def newest_s(self) -> float | None:
        return float(self._t[self._n - 1]) if self._n else None

    def sample(self, t_grid_s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Values at ``t_grid_s`` and whether each may be trusted."""
        if self._n == 0:
            return np.zeros_like(t_grid_s), np.zeros(t_grid_s.shape, dtype=bool)
        t, v = self._t[:self._n], self._v[:self._n]
        values, valid = interpolate_on_grid(t, v, t_grid_s, self.stale_after_s)
        newest = t[-1]
        held = (t_grid_s > newest) & (t_grid_s - newest <= self.stale_after_s)
        values = np.where(held, v[-1], values)
        return values, valid | held
