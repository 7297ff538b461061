"""Alignment of irregular sensor samples onto the 100 Hz grid.

Values are linearly interpolated between the two samples that bracket a grid time (no
added delay, unlike a sample-and-hold, which lags by half a period plus jitter). A grid
time whose bracketing samples are further apart than ``max_gap_s``, or that lies outside
the samples, is marked invalid: a stale signal never turns into a made-up value.
The daemon calls the same function on its ring buffer of received frames.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

GRID_HZ = 100
GRID_DT_S = 1.0 / GRID_HZ
WINDOW_SAMPLES = 10
"""Samples per predictor window (the paper's 10 consecutive 100 Hz samples = 0.1 s)."""


def interpolate_on_grid(t_src_s: NDArray[np.float64], values: NDArray[np.float64],
                        t_grid_s: NDArray[np.float64],
                        max_gap_s: float) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Linear interpolation of ``values`` (sampled at sorted ``t_src_s``) at ``t_grid_s``.

    Returns ``(values_on_grid, valid)``; invalid entries hold the nearest sample's value
    so downstream arithmetic stays finite, but must not be trusted.
    """
    t_src_s = np.asarray(t_src_s, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    t_grid_s = np.asarray(t_grid_s, dtype=np.float64)
    if t_src_s.size == 0:
        return np.zeros_like(t_grid_s), np.zeros(t_grid_s.shape, dtype=bool)
    right = np.searchsorted(t_src_s, t_grid_s, side="left")
    right = np.clip(right, 1, max(1, t_src_s.size - 1))
    left = right - 1
    if t_src_s.size == 1:
        exact = np.abs(t_grid_s - t_src_s[0]) <= 1e-9
        return np.full_like(t_grid_s, values[0]), exact
    t0, t1 = t_src_s[left], t_src_s[right]
    span = t1 - t0
    frac = np.clip((t_grid_s - t0) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    out = values[left] + frac * (values[right] - values[left])
    inside = (t_grid_s >= t_src_s[0] - 1e-9) & (t_grid_s <= t_src_s[-1] + 1e-9)
    valid = inside & (span <= max_gap_s)
    return out, valid
