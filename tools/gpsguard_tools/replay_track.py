"""The GPS a replay writes: every recorded fix at its recorded time, or resampled onto a rate.

By default each fix of the drive becomes one NMEA epoch at its own time, stamped with that
time to the 10 ms NMEA's hhmmss.ss carries (rounded to the nearest). A drive's fixes may come
in any order and repeat: they are written in time order, and a fix whose stamp repeats an
earlier one's is not written again. Both are counted in ``TrackCounts``, which the replay's
summary prints.

Resampling is asked for with a rate: epochs on a grid of 1/rate seconds from the first fix
(to the centisecond), each at the fix within ``GRID_TOLERANCE_S`` of it, else interpolated
linearly between the two fixes around it when they are at most ``BRIDGE_INTERVALS`` median
fix intervals apart. Grid epochs in a longer gap (a tunnel) are not written, and fixes that
are no grid epoch's own are not written either; both are counted.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.geo import LocalFrame
from gpsguard.core.placement import STAMP_S
from gpsguard.nmea import MAX_SPEED_MPS
from gpsguard_tools.drive import F64, Drive

NMEA_RESOLUTION_S = STAMP_S
"""hhmmss.ss: a fix's time is stamped to the nearest 10 ms (the placement's stamps)."""
GRID_TOLERANCE_S = 1e-3
"""A fix this close to a grid epoch is that epoch's fix when resampling."""
BRIDGE_INTERVALS = 1.5
"""Resampling interpolates across at most this many median fix intervals (one missed fix)."""
JUMP_MPS = 30.0
"""A position jump this much faster than the truth is a re-lock: the true speed is reported."""
MAX_RECEIVER_HZ = 20.0
"""The fastest receiver a daemon's ``gps.rate_hz`` accepts: faster drives get a hint."""


@dataclass
class TrackCounts:
    """What became of a drive's fixes in a ``GpsTrack``."""

    recorded: int
    written: int
    duplicates: int = 0
    """Fixes whose stamp repeats an earlier fix's (to NMEA's 10 ms): not written again."""
    out_of_order: int = 0
    """Rows with a time before an earlier row's: written in time order all the same."""
    rate_hz: float | None = None
    """The resampling rate; None: every fix at its recorded time."""
    at_fix: int = 0
    """Resampled epochs that are a fix (within ``GRID_TOLERANCE_S``)."""
    interpolated: int = 0
    """Resampled epochs interpolated between the two fixes around them."""
    in_gaps: int = 0
    """Grid epochs in a gap too long to bridge: not written."""
    off_grid: int = 0
    """Fixes that are no resampled epoch's own: not written (they shape interpolated ones)."""
    unknown_speed: int = 0
    """Epochs whose position jumped faster than a receiver reports: speed field left empty."""
    median_interval_s: float = 0.0

    def summary(self) -> str:
        """One line for the replay's summary: fixes recorded, written, resampled, dropped, why."""
        text = f"GPS: {self.recorded:,} fixes recorded"
        if self.rate_hz is None:
            text += f", {self.written:,} written at their recorded times"
        else:
            text += (f"; resampled to {self.rate_hz:g} Hz: {self.written:,} epochs written "
                     f"({self.at_fix:,} at a fix, {self.interpolated:,} interpolated), "
                     f"{self.off_grid:,} fixes off the grid not written")
            if self.in_gaps:
                text += (f", {self.in_gaps:,} grid epochs in gaps over "
                         f"{BRIDGE_INTERVALS * self.median_interval_s:.3g} s not written")
        if self.unknown_speed:
            text += (f"; {self.unknown_speed:,} jump faster than {MAX_SPEED_MPS:g} m/s from the "
                     "fix before, their speed left empty")
        if self.duplicates:
            text += (f"; {self.duplicates:,} repeat an earlier fix's time (to NMEA's 10 ms), "
                     "not written again")
        if self.out_of_order:
            text += f"; {self.out_of_order:,} out of time order in the drive, written in order"
        return text

    def hint(self) -> str | None:
        """Advice when the fixes come faster than a receiver the daemon accepts, else None."""
        if self.rate_hz is not None or not 0 < self.median_interval_s < 1.0 / MAX_RECEIVER_HZ:
            return None
        return (f"GPS: fixes every {self.median_interval_s * 1e3:.3g} ms, faster than the "
                f"{MAX_RECEIVER_HZ:g} Hz a daemon's gps.rate_hz accepts; --gps-rate 10 writes "
                "them as a 10 Hz receiver would")


@dataclass
class GpsTrack:
    """The GPS as it will be written: times (unix s), positions, speed over ground."""

    t_s: F64
    lat_deg: F64
    lon_deg: F64
    speed_mps: F64
    """NaN where unknown (``TrackCounts.unknown_speed``)."""
    course_deg: F64
    counts: TrackCounts | None = None
    """What became of the drive's fixes (None for fixes read from an NMEA file)."""


@dataclass
class FixOrder:
    """The drive's fix rows to use, in time order without repeated stamps, and what was not."""

    index: NDArray[np.intp]
    duplicates: int
    out_of_order: int


def nmea_stamp_cs(t_unix_s: F64) -> NDArray[np.int64]:
    """Each time as the whole centiseconds NMEA stamps it with (nearest, half to even)."""
    return np.round(np.asarray(t_unix_s) / NMEA_RESOLUTION_S).astype(np.int64)


def fix_order(t_s: F64) -> FixOrder:
    """Rows of ``t_s`` in time order, the first of each repeated stamp only (stable)."""
    behind = int(np.count_nonzero(t_s[1:] < np.maximum.accumulate(t_s)[:-1]))
    order = np.argsort(t_s, kind="stable")
    cs = nmea_stamp_cs(t_s[order])
    keep = np.ones(order.size, dtype=bool)
    keep[1:] = cs[1:] != cs[:-1]
    return FixOrder(order[keep], int(np.count_nonzero(~keep)), behind)


def fixes_in_order(drive: Drive) -> Drive:
    """The drive with its fixes as ``gps_track`` writes them: time order, no repeated stamp."""
    index = fix_order(drive.gps_t_s).index
    return dataclasses.replace(drive, gps_t_s=drive.gps_t_s[index], lat_deg=drive.lat_deg[index],
                               lon_deg=drive.lon_deg[index])


def gps_track(drive: Drive, rate_hz: float | None = None,
              offsets_en: tuple[F64, F64] | None = None) -> GpsTrack:
    """The drive's fixes, offsets (east, north m, one per fix row) added, with their counts.

    ``rate_hz`` None: every fix at its recorded time; else resampled onto that rate.
    """
    frame = LocalFrame(float(drive.lat_deg[0]), float(drive.lon_deg[0]))
    east, north = frame.to_east_north(drive.lat_deg, drive.lon_deg)
    order = fix_order(drive.gps_t_s)
    i = order.index
    t, true_e, true_n = drive.gps_t_s[i], east[i], north[i]
    e, n = true_e, true_n
    if offsets_en is not None:
        e, n = e + offsets_en[0][i], n + offsets_en[1][i]
    median_s = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    counts = TrackCounts(drive.gps_t_s.size, t.size, order.duplicates, order.out_of_order,
                         median_interval_s=median_s)
    if rate_hz is not None:
        t, (true_e, true_n, e, n) = _resample(t, [true_e, true_n, e, n], rate_hz,
                                              BRIDGE_INTERVALS * median_s, counts)
    true_speed, true_course = _motion(t, true_e, true_n)
    speed, course = _motion(t, e, n)
    jump = speed > true_speed + JUMP_MPS
    speed = np.where(jump, true_speed, speed)
    course = np.where(jump, true_course, course)
    # a glitch in the recording (or a stale fix re-stamped): no receiver reports such a speed
    unknown = ~(speed <= MAX_SPEED_MPS)
    counts.unknown_speed = int(np.count_nonzero(unknown))
    speed = np.where(unknown, np.nan, speed)
    lat, lon = frame.to_lat_lon(e, n)
    return GpsTrack(t, lat, lon, speed, course, counts)


def _resample(t: F64, columns: list[F64], rate_hz: float, bridge_s: float,
              counts: TrackCounts) -> tuple[F64, list[F64]]:
    """Grid times and the columns on them; fills the resampling part of ``counts``."""
    period_s = 1.0 / rate_hz
    start_s = np.ceil(t[0] / NMEA_RESOLUTION_S - 1e-6) * NMEA_RESOLUTION_S
    last = int(np.floor((t[-1] + GRID_TOLERANCE_S - start_s) / period_s))
    grid = start_s + period_s * np.arange(last + 1)
    after = np.minimum(np.searchsorted(t, grid), t.size - 1)
    before = np.maximum(after - 1, 0)
    nearest = np.where(np.abs(t[before] - grid) <= np.abs(t[after] - grid), before, after)
    at_fix = np.abs(t[nearest] - grid) <= GRID_TOLERANCE_S
    bracketed = (t[before] < grid) & (grid < t[after]) & (t[after] - t[before] <= bridge_s)
    between = ~at_fix & bracketed
    written = at_fix | between
    weight = np.where(between, (grid - t[before]) / np.maximum(t[after] - t[before], 1e-12), 0.0)
    out_t = np.where(at_fix, t[nearest], grid)[written]
    out = []
    for c in columns:
        value = np.where(at_fix, c[nearest], c[before] + weight * (c[after] - c[before]))
        out.append(value[written])
    counts.rate_hz = float(rate_hz)
    counts.written = int(np.count_nonzero(written))
    counts.at_fix = int(np.count_nonzero(at_fix))
    counts.interpolated = int(np.count_nonzero(between))
    counts.in_gaps = int(grid.size - counts.written)
    counts.off_grid = int(t.size - np.unique(nearest[at_fix]).size)
    return out_t, out


def _motion(t: F64, e: F64, n: F64) -> tuple[F64, F64]:
    """Speed (m/s) and course (deg) from each written fix's predecessor; 0 at the first."""
    de, dn = np.diff(e, prepend=e[:1]), np.diff(n, prepend=n[:1])
    dt = np.diff(t, prepend=t[:1] - 1.0)
    return np.hypot(de, dn) / dt, np.degrees(np.arctan2(de, dn)) % 360.0
