"""Fix times as a real logger records them: a slower receiver, receive latency, polling.

The synthetic drives (``synth.py``) stamp every fix exactly on its receiver's grid (whole
multiples of 1/rate). Real recordings do not: a logger stamps a fix when it receives it, so a
1 Hz receiver's fixes arrive at 1 s ± tens of ms, and a telematics logger that polls its GPS
every few hundred ms stamps the latest fix with the poll's time. These helpers turn a
synthetic drive into such a recording, for tests and benchmarks of the code that has to place
those fixes. Only the GPS stream changes: positions stay those the receiver computed, only
their times move (and, when polled, repeat). CAN speed and yaw rate are untouched.

Every result is a new ``Drive`` whose fix times strictly increase (a serial line delivers
fixes in order), so it can be written as an HDD session; ``metadata["receive_times"]`` lists
what was done, in order.

- ``at_rate(drive, 1.0)``: the fixes on a 1 Hz grid, as a 1 Hz receiver would give them.
- ``jitter_fixes(drive, rng)``: each fix stamped late or early by receive latency.
- ``poll_fixes(drive, rng)``: the latest fix read every 140-440 ms, stamped with the poll.
- ``jittered_1hz(drive, rng)`` and ``polled(drive, rng)``: the two real-drive shapes in one call.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from gpsguard_tools.drive import F64, Drive

GRID_TOLERANCE_S = 1e-3
"""A fix within this of the rate's grid is on it (synthetic fix times are 10 ms multiples)."""
ORDER_STEP_S = 1e-3
"""The least spacing kept between consecutive stamps: a later fix is never stamped earlier."""
JITTER_SD_S = 0.02
JITTER_MAX_S = 0.05
POLL_MIN_S = 0.14
POLL_MAX_S = 0.44
STALE_INTERVALS = 1.5
"""A polled fix older than this many of the receiver's fix intervals is no fix (an outage)."""


def at_rate(drive: Drive, rate_hz: float) -> Drive:
    """The drive's fixes on the ``rate_hz`` grid (whole multiples of 1/rate_hz unix seconds).

    A synthetic 10 Hz drive gives a 1 Hz one with ``rate_hz=1``. Raises ValueError when no
    fix lies on that grid.
    """
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    phase = drive.gps_t_s * rate_hz
    keep = np.abs(phase - np.round(phase)) < GRID_TOLERANCE_S * rate_hz
    if not keep.any():
        raise ValueError(f"{drive.name}: no fix lies on the {rate_hz:g} Hz grid")
    return _with_fixes(drive, drive.gps_t_s[keep], keep.nonzero()[0],
                       {"step": "at_rate", "rate_hz": float(rate_hz)})


def jitter_fixes(drive: Drive, rng: np.random.Generator, sd_s: float = JITTER_SD_S,
                 max_s: float = JITTER_MAX_S) -> Drive:
    """Each fix stamped off its time by receive latency: normal(0, ``sd_s``), clipped to ± ``max_s``.

    Positions stay. Where two stamps would cross (``max_s`` at least half the fix period),
    the later fix is stamped ``ORDER_STEP_S`` after the earlier, as a serial line delivers them.
    """
    if sd_s < 0 or max_s < 0:
        raise ValueError(f"sd_s and max_s must be >= 0, got {sd_s}, {max_s}")
    offset_s = np.clip(rng.normal(0.0, sd_s, drive.gps_t_s.size), -max_s, max_s)
    t_s = _in_order(drive.gps_t_s + offset_s)
    return _with_fixes(drive, t_s, np.arange(t_s.size),
                       {"step": "jitter_fixes", "sd_s": float(sd_s), "max_s": float(max_s)})


def poll_fixes(drive: Drive, rng: np.random.Generator, min_interval_s: float = POLL_MIN_S,
               max_interval_s: float = POLL_MAX_S) -> Drive:
    """The latest fix read at polls spaced uniform(``min_interval_s``, ``max_interval_s``) apart.

    Each poll is stamped with its own time and carries the newest fix at or before it: a
    receiver slower than the polling gives the same position under several stamps. A poll
    whose newest fix is older than ``STALE_INTERVALS`` median fix intervals (an outage: the
    receiver has no fix to give) records nothing. The first poll falls within
    ``max_interval_s`` after the first fix.
    """
    if not 0 < min_interval_s <= max_interval_s:
        raise ValueError("need 0 < min_interval_s <= max_interval_s, got "
                         f"{min_interval_s}, {max_interval_s}")
    first_s, last_s = float(drive.gps_t_s[0]), float(drive.gps_t_s[-1])
    mean_s = (min_interval_s + max_interval_s) / 2
    count = int((last_s - first_s) / min_interval_s) + 2
    start_s = first_s + rng.uniform(0.0, max_interval_s)
    gaps_s = rng.uniform(min_interval_s, max_interval_s, count)
    poll_s = start_s + np.concatenate([[0.0], np.cumsum(gaps_s)])
    poll_s = poll_s[poll_s <= last_s]
    if poll_s.size == 0:
        raise ValueError(f"{drive.name}: too short to poll every {mean_s:g} s")
    source = np.searchsorted(drive.gps_t_s, poll_s, side="right") - 1
    period_s = float(np.median(np.diff(drive.gps_t_s))) if drive.gps_t_s.size > 1 else np.inf
    fresh = poll_s - drive.gps_t_s[source] <= STALE_INTERVALS * period_s
    poll_s, source = poll_s[fresh], source[fresh]
    return _with_fixes(drive, poll_s, source,
                       {"step": "poll_fixes", "min_interval_s": float(min_interval_s),
                        "max_interval_s": float(max_interval_s)})


def jittered_1hz(drive: Drive, rng: np.random.Generator, sd_s: float = JITTER_SD_S,
                 max_s: float = JITTER_MAX_S) -> Drive:
    """A 1 Hz receiver's fixes as its logger stamps them (drive 1 of issue 18's shape)."""
    return jitter_fixes(at_rate(drive, 1.0), rng, sd_s, max_s)


def polled(drive: Drive, rng: np.random.Generator, min_interval_s: float = POLL_MIN_S,
           max_interval_s: float = POLL_MAX_S) -> Drive:
    """The fixes as a telematics logger polls them (drive 3 of issue 18's shape)."""
    return poll_fixes(drive, rng, min_interval_s, max_interval_s)


def _in_order(t_s: F64) -> F64:
    """``t_s`` made strictly increasing by ``ORDER_STEP_S`` at least, moving only later stamps."""
    step = ORDER_STEP_S * np.arange(t_s.size)
    return np.maximum.accumulate(t_s - step) + step


def _with_fixes(drive: Drive, t_s: F64, source: np.ndarray, step: dict[str, Any]) -> Drive:
    metadata = dict(drive.metadata)
    metadata["receive_times"] = [*metadata.get("receive_times", []), step]
    return dataclasses.replace(drive, gps_t_s=np.asarray(t_s, dtype=np.float64),
                               lat_deg=drive.lat_deg[source].copy(),
                               lon_deg=drive.lon_deg[source].copy(), metadata=metadata)
