"""A receiver's own noise, from the standstill fixes of clean drives, at any fix rate.

What the calibration's reference filter (``Calibration.reference_noise_m``,
``reference_wander_m2_s``) and its baseline (``reference_baseline_m``) are set from. Pairs of
fixes are counted in fixes, not epochs: a 1 Hz receiver has a fix every tenth epoch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import pairwise

import numpy as np

from gpsguard.core.monitor import GpsFix
from gpsguard.core.reference import ReferenceConfig
from gpsguard.receiver_watch import BASELINE_BIAS
from gpsguard_tools.prepare import EPOCH_S, PreparedDrive, epoch_fixes


def reference_baseline_m(drives: Sequence[PreparedDrive]) -> float:
    """``Calibration.reference_baseline_m`` for a receiver with the fix noise of these
    drives (from standstill), or 0 when it is within the heading initialisation's own 5 m
    (cm-level fixes: epoch-by-epoch learning is unbiased enough)."""
    still = []
    for d in drives:
        for a, b in standstill_fix_pairs(d, 1, first_still=False):
            still += [b.east_m - a.east_m, b.north_m - a.north_m]
    if len(still) <= 10:
        return 0.0
    baseline = float(np.std(still)) / math.sqrt(BASELINE_BIAS)
    return baseline if baseline > ReferenceConfig().init_baseline_m else 0.0


GAP_FACTOR = 1.5
"""Two fixes further apart than this × the drive's fix interval have one missing between."""


def fix_interval_s(fixes: Sequence[GpsFix | None]) -> float:
    """The drive's fix interval: the median time between fixes, in whole epochs."""
    t = np.array([f.t_s for f in fixes if f is not None])
    if t.size < 2:
        return EPOCH_S
    return max(1, round(float(np.median(np.diff(t))) / EPOCH_S)) * EPOCH_S


def standstill_fix_pairs(d: PreparedDrive, lag_fixes: int, first_still: bool = True
                         ) -> list[tuple[GpsFix, GpsFix]]:
    """Pairs of fixes ``lag_fixes`` fixes apart within a standstill, at any fix rate: the
    later fix's epoch and every epoch back to the earlier one (its own too when
    ``first_still``) stationary, and no fix missing between them (``GAP_FACTOR``)."""
    fixes = epoch_fixes(d, d.gps_east_m, d.gps_north_m)
    at = [k for k, f in enumerate(fixes) if f is not None]
    moving = np.cumsum([0] + [0 if m is not None and m.stationary else 1 for m in d.motions])
    limit_s = GAP_FACTOR * fix_interval_s(fixes)
    pairs: list[tuple[GpsFix, GpsFix]] = []
    for j in range(lag_fixes, len(at)):
        a, b = at[j - lag_fixes], at[j]
        if moving[b + 1] - moving[a if first_still else a + 1] > 0:
            continue
        chain = [f for k in at[j - lag_fixes:j + 1] if (f := fixes[k]) is not None]
        if all(y.t_s - x.t_s <= limit_s for x, y in pairwise(chain)):
            pairs.append((chain[0], chain[-1]))
    return pairs


WANDER_LAG_S = 5.0
"""The receiver's wandering error is measured from standstill fixes this far apart."""


def receiver_error(drives: Sequence[PreparedDrive]) -> tuple[float, float]:
    """(``Calibration.reference_noise_m``, ``reference_wander_m2_s``) of these drives'
    receiver, from standstill fixes: the per-axis σ of the displacement between two
    consecutive fixes, and how much the variance of the displacement between fixes
    ``WANDER_LAG_S`` apart exceeds it, per second (a wandering error's 2σ²/τ; the crawl
    at the ends of a standstill adds to it, so it errs on the large side)."""
    short: list[float] = []
    long: list[float] = []
    lag_s = WANDER_LAG_S
    for d in drives:
        interval_s = fix_interval_s(epoch_fixes(d, d.gps_east_m, d.gps_north_m))
        lag_fixes = max(2, round(WANDER_LAG_S / interval_s))
        lag_s = lag_fixes * interval_s - interval_s
        for lag, out in ((1, short), (lag_fixes, long)):
            for a, b in standstill_fix_pairs(d, lag):
                out += [b.east_m - a.east_m, b.north_m - a.north_m]
    if len(short) <= 10 or len(long) <= 10:
        return 0.0, 0.0
    noise = float(np.std(short))
    return noise, max(0.0, (float(np.var(long)) - noise ** 2) / lag_s)
