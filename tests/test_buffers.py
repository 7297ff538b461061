"""The daemon's CAN ring buffer samples an epoch's grid exactly as ``core.align`` would.

``SignalBuffer.sample`` walks the 10 grid times in plain Python (numpy's per-call cost
dominates on 10 samples); these tests hold it to the array implementation the offline
tools use — bit for bit — plus the hold past the newest sample.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gpsguard.core.align import interpolate_on_grid
from gpsguard.runtime.buffers import SignalBuffer

PROPERTY = settings(max_examples=500, deadline=None, derandomize=True, database=None)


def reference(t: list[float], v: list[float], grid: np.ndarray, stale_s: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """``interpolate_on_grid`` plus the hold of the newest value (the buffer's contract)."""
    if not t:
        return np.zeros_like(grid), np.zeros(grid.shape, dtype=bool)
    ts, vs = np.array(t), np.array(v)
    values, valid = interpolate_on_grid(ts, vs, grid, stale_s)
    held = (grid > ts[-1]) & (grid - ts[-1] <= stale_s)
    return np.where(held, vs[-1], values), valid | held


@st.composite
def buffers(draw: st.DrawFn) -> tuple[list[float], list[float], np.ndarray, float]:
    gaps = draw(st.lists(st.floats(1e-4, 0.2), max_size=40))
    t0 = draw(st.floats(-5.0, 5.0))
    some: bool = draw(st.booleans())
    t: list[float] = [float(x) for x in np.cumsum([t0, *gaps])] if some or gaps else []
    v = draw(st.lists(st.floats(-60.0, 60.0), min_size=len(t), max_size=len(t)))
    start = draw(st.floats(-6.0, 14.0))
    step = draw(st.sampled_from([0.001, 0.01, 0.03]))
    grid = start + (np.arange(10) + 0.5) * step
    on_samples: bool = draw(st.booleans())
    if t and on_samples:  # grid times on the samples themselves
        grid = np.sort(np.array(draw(st.lists(st.sampled_from(t), min_size=10, max_size=10))))
    return t, v, grid, draw(st.sampled_from([0.0, 0.02, 0.05, 0.25]))


@PROPERTY
@given(buffers())
def test_sample_matches_align_bit_for_bit(case: tuple[list[float], list[float], np.ndarray, float]
                                          ) -> None:
    t, v, grid, stale_s = case
    buffer = SignalBuffer(stale_s)
    for ts, vs in zip(t, v, strict=True):
        assert buffer.append(ts, vs)
    values, valid = buffer.sample(grid)
    want_values, want_valid = reference(t, v, grid, stale_s)
    assert valid.tolist() == want_valid.tolist()
    assert values.tobytes() == want_values.tobytes()


def test_unsorted_grid_is_still_right() -> None:
    buffer = SignalBuffer(0.05)
    for i in range(20):
        buffer.append(0.01 * i, float(i))
    grid = np.array([0.155, 0.015, 0.105, 0.005])
    values, valid = buffer.sample(grid)
    want_values, want_valid = reference([0.01 * i for i in range(20)],
                                        [float(i) for i in range(20)], grid, 0.05)
    assert values.tolist() == want_values.tolist() and valid.all() and want_valid.all()


def test_full_buffer_keeps_the_newest_half_and_drops_late_samples() -> None:
    buffer = SignalBuffer(0.05, capacity=8)
    for i in range(9):
        buffer.append(0.01 * i, float(10 * i))
    assert not buffer.append(0.03, 0.0) and buffer.out_of_order == 1
    assert buffer.newest_s == 0.08
    values, valid = buffer.sample(np.array([0.045, 0.075, 0.12, 0.14]))
    assert values.tolist() == [45.0, 75.0, 80.0, 80.0]
    assert valid.tolist() == [True, True, True, False]
    # the oldest half was dropped to make room: a time before what is kept is not inside
    assert not buffer.sample(np.array([0.02]))[1][0]
