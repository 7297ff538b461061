"""Geodesy for short baselines: the paper's haversine (eq. 1) and a local east/north frame.

Both use the paper's Earth radius, r = 6,378,000 m, so a displacement measured in the local
frame and its haversine length agree to well under a millimetre over the distances a car
covers between two GPS epochs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

EARTH_RADIUS_M = 6_378_000.0


def haversine_m(lat1_deg: ArrayLike, lon1_deg: ArrayLike, lat2_deg: ArrayLike,
                lon2_deg: ArrayLike) -> NDArray[np.float64]:
    """Great-circle distance in metres between two points (degrees), the paper's eq. 1."""
    lat1 = np.radians(np.asarray(lat1_deg, dtype=np.float64))
    lat2 = np.radians(np.asarray(lat2_deg, dtype=np.float64))
    dlat = lat2 - lat1
    dlon = np.radians(np.asarray(lon2_deg, dtype=np.float64) - np.asarray(lon1_deg, dtype=np.float64))
    a = np.sin(dlat / 2.0) ** 2 + np.cos(lat1) * np.cos(lat2) * np.sin(dlon / 2.0) ** 2
    return 2.0 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


@dataclass(frozen=True)
class LocalFrame:
    """East/north metres around an origin (equirectangular tangent plane).

    Good to a few centimetres per kilometre from the origin; the detector only ever
    differences two nearby fixes, so the error that matters is far below GPS noise.
    """

    origin_lat_deg: float
    origin_lon_deg: float
    _cos_lat0: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_cos_lat0", float(np.cos(np.radians(self.origin_lat_deg))))

    def to_east_north(self, lat_deg: ArrayLike,
                      lon_deg: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(east_m, north_m) of the given points."""
        lat = np.asarray(lat_deg, dtype=np.float64)
        lon = np.asarray(lon_deg, dtype=np.float64)
        cos_lat0 = self._cos_lat0
        east = EARTH_RADIUS_M * cos_lat0 * np.radians(lon - self.origin_lon_deg)
        north = EARTH_RADIUS_M * np.radians(lat - self.origin_lat_deg)
        return east, north

    def point_to_east_north(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """``to_east_north`` of one point, in plain floats (the same arithmetic, the same
        result; numpy's per-call cost on a scalar is many times the arithmetic)."""
        east = EARTH_RADIUS_M * self._cos_lat0 * math.radians(lon_deg - self.origin_lon_deg)
        north = EARTH_RADIUS_M * math.radians(lat_deg - self.origin_lat_deg)
        return east, north

    def to_lat_lon(self, east_m: ArrayLike,
                   north_m: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(lat_deg, lon_deg) of the given east/north points; inverse of ``to_east_north``."""
        cos_lat0 = self._cos_lat0
        lat = self.origin_lat_deg + np.degrees(np.asarray(north_m, dtype=np.float64) / EARTH_RADIUS_M)
        lon = self.origin_lon_deg + np.degrees(
            np.asarray(east_m, dtype=np.float64) / (EARTH_RADIUS_M * cos_lat0))
        return lat, lon
