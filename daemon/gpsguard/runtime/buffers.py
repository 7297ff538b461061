"""Ring buffers of recent CAN samples, sampled onto grid times on demand."""

from __future__ import annotations

import math
from array import array
from bisect import bisect_left
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

EXACT_S = 1e-9
"""How close a grid time must be to the only sample, or to the ends, to count as inside
(as in ``core.align.interpolate_on_grid``)."""


class SignalBuffer:
    """The last ``capacity`` samples of one signal (time on the daemon clock, value in SI).

    Grid times between two samples are interpolated exactly as ``core.align.interpolate_on_grid``
    does for a whole drive (linear between the bracketing samples, invalid across a gap longer
    than ``stale_after_s`` or outside the samples); grid times after the newest sample hold its
    value for up to ``stale_after_s`` — the GPS epoch usually arrives a few ms after the last
    CAN frame before it — and are invalid beyond that.

    An epoch samples 10 grid times; on so few, numpy's per-call cost (paid cold: the loop
    sleeps between epochs) is most of the work, so this walks them in plain Python —
    the same IEEE arithmetic, so the same values (``tests/test_buffers.py`` checks it
    against ``interpolate_on_grid``).
    """

    def __init__(self, stale_after_s: float, capacity: int = 8192) -> None:
        self.stale_after_s = stale_after_s
        self._t = array("d")
        self._v = array("d")
        self._capacity = capacity
        self.out_of_order = 0

    def append(self, t_s: float, value: float) -> bool:
        """Add a sample; a sample older than the newest is counted and dropped."""
        t = self._t
        if t and t_s <= t[-1]:
            self.out_of_order += 1
            return False
        if len(t) == self._capacity:
            drop = len(t) - self._capacity // 2
            del t[:drop]
            del self._v[:drop]
        t.append(t_s)
        self._v.append(value)
        return True

    @property
    def newest_s(self) -> float | None:
        return self._t[-1] if self._t else None

    def sample(self, t_grid_s: Sequence[float] | NDArray[np.float64]
               ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Values at ``t_grid_s`` (ascending, as an epoch's grid is) and whether each may be trusted."""
        t, v, n = self._t, self._v, len(self._t)
        grid = t_grid_s.tolist() if isinstance(t_grid_s, np.ndarray) else t_grid_s
        if n == 0:
            return np.zeros(len(grid)), np.zeros(len(grid), dtype=bool)
        stale, first, newest, last = self.stale_after_s, t[0], t[-1], v[-1]
        values: list[float] = []
        valid: list[bool] = []
        right, previous = 1, -math.inf
        for g in grid:
            if g < previous:
                right = 1  # not sorted after all: search from the start
            previous = g
            if g > newest and g - newest <= stale:
                values.append(last)  # held past the newest sample
                valid.append(True)
                continue
            if n == 1:
                values.append(last)
                valid.append(abs(g - first) <= EXACT_S)
                continue
            right = min(max(bisect_left(t, g, right - 1), 1), n - 1)
            t0, t1 = t[right - 1], t[right]
            span = t1 - t0
            frac = min(max((g - t0) / (span if span > 0 else 1.0), 0.0), 1.0)
            v0 = v[right - 1]
            values.append(v0 + frac * (v[right] - v0))
            valid.append(first - EXACT_S <= g <= newest + EXACT_S and span <= stale)
        return np.array(values), np.array(valid)
