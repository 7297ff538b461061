"""Position quantization: the grid a receiver's (or a logger's) positions sit on.

Some receivers and loggers give positions to a few decimals of a degree: 4 decimals are
steps of 11.1 m north. NMEA gives minutes (``ddmm.mmmm``), so every NMEA position sits on
the grid of its printed minute decimals: with 4 of them, 1e-4′ (0.19 m north), the format's
resolution, not a coarse receiver. ``position_steps`` finds, per axis, the coarsest
decimal grid of degrees or of minutes, down to about 1 cm, that nearly every distinct
latitude (longitude) lies on; ``fixes_quantum`` what of it the error model carries
(``core.quantum``). Pure: numbers in, numbers out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gpsguard.core.geo import EARTH_RADIUS_M
from gpsguard.core.quantum import PositionQuantum

MIN_DISTINCT = 8
"""Distinct values an axis needs before its grid is told: a handful of values on a fine grid
may all lie on a coarser one by chance (each one in 3 to 10)."""
FIT_FRACTION = 0.9
"""Share of the distinct values that must lie on a grid: a few off it (a corrupt or
interpolated fix) do not hide it."""
FIT_TOLERANCE = 1e-3
"""How far from a grid point (in steps) a value still lies on it: far above the float
rounding of a parsed position, far below what chance gives."""
FORMAT_RESOLUTION_M = 1.0
"""A grid finer than this (a step north) is the format's resolution (NMEA's minute decimals,
a binary protocol's 1e-7°), not a coarse receiver: far below any receiver's error."""

METRES_PER_DEG = EARTH_RADIUS_M * math.pi / 180.0
"""North, per degree of latitude (the local frame's, ``core.geo``)."""


@dataclass(frozen=True)
class Grid:
    """Steps of 1e-``decimals`` of a degree, or of a minute (``minutes``)."""

    decimals: int
    minutes: bool

    @property
    def step_deg(self) -> float:
        return 10.0 ** -self.decimals / (60.0 if self.minutes else 1.0)

    @property
    def name(self) -> str:
        return f"1e-{self.decimals}{'′' if self.minutes else '°'}"

    def fits(self, values_deg: NDArray[np.float64]) -> bool:
        """Whether at least ``FIT_FRACTION`` of ``values_deg`` lie on this grid."""
        steps = values_deg * (60.0 if self.minutes else 1.0) * 10.0 ** self.decimals
        on_grid = np.abs(steps - np.round(steps)) <= FIT_TOLERANCE
        return bool(np.mean(on_grid) >= FIT_FRACTION)


GRIDS = tuple(sorted([Grid(d, False) for d in range(2, 8)] + [Grid(d, True) for d in range(1, 6)],
                     key=lambda g: -g.step_deg))
"""Candidate grids, coarsest first: 1e-2° … 1e-7° (1.1 cm), 1e-1′ … 1e-5′ (1.9 cm)."""


@dataclass(frozen=True)
class PositionSteps:
    """The grid each axis sits on (None: none found, or too few distinct values to tell)
    and its step in metres at the fixes' latitude."""

    lat: Grid | None
    lon: Grid | None
    north_m: float | None
    east_m: float | None
    distinct: tuple[int, int]
    """Distinct latitudes and longitudes judged."""

    @property
    def lat_step_deg(self) -> float | None:
        return None if self.lat is None else self.lat.step_deg

    @property
    def lon_step_deg(self) -> float | None:
        return None if self.lon is None else self.lon.step_deg

    def text(self) -> str | None:
        """What gps-check says, e.g. "positions in steps of 1e-4°: 11.1 m north, 7.4 m
        east" (None: not quantized)."""
        if self.lat is None and self.lon is None:
            return None
        if self.lat == self.lon:
            assert self.lat is not None
            text = (f"positions in steps of {self.lat.name}: {_metres(self.north_m)} north, "
                    f"{_metres(self.east_m)} east")
        else:
            parts = [f"{axis} in steps of {g.name} ({_metres(m)} {way})"
                     for axis, g, m, way in (("latitudes", self.lat, self.north_m, "north"),
                                             ("longitudes", self.lon, self.east_m, "east"))
                     if g is not None]
            text = "; ".join(parts)
        grids = [g for g in (self.lat, self.lon) if g is not None]
        coarsest = max(grids, key=lambda g: g.step_deg)
        fine = coarsest.step_deg * METRES_PER_DEG < FORMAT_RESOLUTION_M
        if coarsest.minutes:
            text += f" (NMEA's {coarsest.decimals} decimals of a minute: " + (
                "the format's resolution, not a coarse receiver)" if fine
                else "the receiver prints no more)")
        elif fine:
            text += " (the format's resolution, not a coarse receiver)"
        return text

    def as_dict(self) -> dict[str, Any]:
        return {"lat_step_deg": self.lat_step_deg, "lon_step_deg": self.lon_step_deg,
                "lat_grid": None if self.lat is None else self.lat.name,
                "lon_grid": None if self.lon is None else self.lon.name,
                "north_m": self.north_m, "east_m": self.east_m,
                "distinct": list(self.distinct), "text": self.text()}


def _metres(m: float | None) -> str:
    if m is None:
        return "?"
    return f"{m:.1f} m" if m >= 1.0 else f"{m:.2f} m" if m >= 0.1 else f"{m:.3f} m"


def axis_grid(values_deg: ArrayLike) -> tuple[Grid | None, int]:
    """The coarsest of ``GRIDS`` the values lie on (None: none, or fewer than
    ``MIN_DISTINCT`` distinct values), and how many distinct values there were."""
    values = np.asarray(values_deg, dtype=np.float64)
    distinct = np.unique(values[np.isfinite(values)])
    if distinct.size < MIN_DISTINCT:
        return None, int(distinct.size)
    return next((g for g in GRIDS if g.fits(distinct)), None), int(distinct.size)


def on_a_carried_grid(lat_deg: ArrayLike, lon_deg: ArrayLike) -> bool:
    """Whether every distinct latitude and every distinct longitude so far lies on a grid the
    error model would carry (``FORMAT_RESOLUTION_M`` or coarser), however few they are: a
    full-precision or NMEA-printed position lies on one by chance once in 500 or in 10 (per
    value and axis), a rounded one always."""
    carried = [g for g in GRIDS if g.step_deg * METRES_PER_DEG >= FORMAT_RESOLUTION_M]
    for values in (lat_deg, lon_deg):
        v = np.asarray(values, dtype=np.float64)
        distinct = np.unique(v[np.isfinite(v)])
        if distinct.size == 0 or not any(g.fits(distinct) for g in carried):
            return False
    return True


def fix_interval_s(t_s: ArrayLike) -> float:
    """The median interval between consecutive fix times (s; NaN for fewer than two)."""
    t = np.asarray(t_s, dtype=np.float64)
    return float(np.median(np.diff(t))) if t.size >= 2 else math.nan


def error_quantum(steps: PositionSteps, interval_s: float) -> PositionQuantum | None:
    """The grid the error model carries (``core.quantum``) for fixes on ``steps`` every
    ``interval_s``: the axes on a grid of at least ``FORMAT_RESOLUTION_M`` (a finer one, the
    format's resolution, adds at most (1 m)²/12 to a receiver's metres of error and is left
    out, so full-precision and NMEA-printed positions judge alike); None: none such."""
    north, east = (m if m is not None and m >= FORMAT_RESOLUTION_M else 0.0
                   for m in (steps.north_m, steps.east_m))
    if (north == 0.0 and east == 0.0) or not interval_s > 0.0:
        return None
    return PositionQuantum(north, east, interval_s)


def fixes_quantum(lat_deg: ArrayLike, lon_deg: ArrayLike, t_s: ArrayLike
                  ) -> tuple[PositionSteps, PositionQuantum | None]:
    """The grid of a run of fixes (degrees, times in s) and what the error model carries of
    it: the one measurement the offline tools (per session) and the daemon (its first
    fixes) both make."""
    steps = position_steps(lat_deg, lon_deg)
    return steps, error_quantum(steps, fix_interval_s(t_s))


def quantum_text(quantum: PositionQuantum) -> str:
    """What the log and gps-check say the error model carries."""
    north, east = quantum.sigma_m
    return f"in the error model: σ = q/√12 = {north:.2f} m north, {east:.2f} m east per fix"


def position_steps(lat_deg: ArrayLike, lon_deg: ArrayLike) -> PositionSteps:
    """The grid of the fixes' latitudes and longitudes (degrees), with the steps in metres
    north and east at their median latitude."""
    lat = np.asarray(lat_deg, dtype=np.float64)
    lat_grid, n_lat = axis_grid(lat)
    lon_grid, n_lon = axis_grid(lon_deg)
    finite = lat[np.isfinite(lat)]
    cos_lat = math.cos(math.radians(float(np.median(finite)))) if finite.size else math.nan
    north = None if lat_grid is None else lat_grid.step_deg * METRES_PER_DEG
    east = None if lon_grid is None else lon_grid.step_deg * METRES_PER_DEG * cos_lat
    return PositionSteps(lat_grid, lon_grid, north, east, (n_lat, n_lon))
