"""The latched track: where the car is, dead-reckoned with the monitor's own predictions.

A track is dead-reckoned from the last clean fix. When the consistency check raises the
alarm, the track restarts where the slow reference puts the car, dead-reckoned from the
fix the firing horizon compared with (a drift has already moved the last clean fix); while
latched, the monitor's reference keeps learning from displacements the per-epoch checks
find clean (a held offset does not disturb them). The GPS agrees with the track within
``clear_sigmas`` of its expected error — but at most ``clear_fraction`` of the largest
disagreement seen while latched, and at least ``clear_sigmas`` × the fix noise (or the σ
of the track's start); the monitor decides when that clears the alarm. The track's own
error bound (``sigma_m``) grows with its age, distance and lever: once it covers the
disagreement the track can no longer vouch for the alarm (``core.alarm``, ``unverified``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gpsguard.core.consistency.models import ConsistencyConfig, ErrorModel


@dataclass
class LatchedTrack:
    """Dead-reckoning from a fix with the monitor's own predictions."""

    gps_east_m: float
    gps_north_m: float
    east_m: float = 0.0
    north_m: float = 0.0
    distance_m: float = 0.0
    peak_residual_m: float = 0.0
    base_sigma_m: float = 0.0
    """σ of where the track started (0 at a fix; the slow reference's, after a drift)."""
    age_s: float = 0.0
    """Time dead-reckoned since the track started."""
    lever_m_s: float = 0.0
    """∫ v·(t − t0) dt since the start: what a residual gyro bias turns the track by."""

    def advance(self, predicted_en: tuple[float, float], duration_s: float = 0.0) -> None:
        d = math.hypot(*predicted_en)
        self.east_m += predicted_en[0]
        self.north_m += predicted_en[1]
        self.distance_m += d
        self.lever_m_s += d * (self.age_s + 0.5 * duration_s)
        self.age_s += duration_s

    def sigma_m(self, model: ErrorModel) -> float:
        """The track's own error bound (m, per axis): where it started, the fix noise and
        the receiver's wander over its age, the heading and scale error over its distance
        (``track_distance_sigma``) and the residual gyro bias over its lever."""
        return math.sqrt(self.base_sigma_m ** 2 + model.track_sigma_m(self.distance_m) ** 2
                         + model.markov_var_m2(self.age_s)
                         + (model.bias_sigma_rps * self.lever_m_s) ** 2)

    def start_sigma_m(self, model: ErrorModel) -> float:
        """``sigma_m`` at the track's start: where it started and the fix noise."""
        return math.sqrt(self.base_sigma_m ** 2 + model.track_sigma_m(0.0) ** 2)

    def agrees(self, east_m: float, north_m: float, model: ErrorModel,
               config: ConsistencyConfig) -> tuple[bool, float, float, float]:
        """(agrees, residual m, tolerance m, bound m) of a fix against the track. The
        bound is what the track's drift since its start explains: ``clear_sigmas`` ×
        ``sigma_m`` once that has grown past the residual from beyond ``clear_sigmas`` ×
        ``start_sigma_m``; 0 while the start alone explains the residual (the track
        never could tell it, so its age says nothing)."""
        r = math.hypot(east_m - self.gps_east_m - self.east_m,
                       north_m - self.gps_north_m - self.north_m)
        self.peak_residual_m = max(self.peak_residual_m, r)
        expected = config.clear_sigmas * model.track_sigma_m(self.distance_m)
        floor = config.clear_sigmas * max(model.track_sigma_m(0.0), self.base_sigma_m)
        tol = max(floor, min(expected, config.clear_fraction * self.peak_residual_m))
        grown = r > config.clear_sigmas * self.start_sigma_m(model)
        bound = config.clear_sigmas * self.sigma_m(model) if grown else 0.0
        return r <= tol, r, tol, bound
