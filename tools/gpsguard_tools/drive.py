"""A drive in memory, in the units of the Honda Research Institute Driving Dataset (HDD)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


@dataclass
class Drive:
    """One session's sensor streams, each with its own unix timestamps (seconds).

    Units and sign conventions are HDD's: speed in km/h, yaw rate in deg/s with positive =
    clockwise (a right turn). GPS carries no Doppler speed (HDD's rtk_pos.csv has none);
    GPS speed is derived from consecutive fixes downstream. ``metadata`` holds what the session folder records
    about itself (for synthetic drives: the sensor-error parameters and seed).
    """

    name: str
    speed_t_s: F64
    speed_kmh: F64
    yaw_t_s: F64
    yaw_rate_dps_cw: F64
    gps_t_s: F64
    lat_deg: F64
    lon_deg: F64
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """Span covered by all three streams together."""
        start = max(self.speed_t_s[0], self.yaw_t_s[0], self.gps_t_s[0])
        end = min(self.speed_t_s[-1], self.yaw_t_s[-1], self.gps_t_s[-1])
        return float(max(0.0, end - start))
