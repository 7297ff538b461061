"""Kinematic vehicle truth for synthetic drives: a route of urban, suburban and highway driving.

The route is built manoeuvre by manoeuvre (speed changes, holds, stops, turns, curves, lane
changes) as 100 Hz pieces of true speed (m/s) and true yaw rate (rad/s, positive = clockwise,
HDD's sign), then integrated into a heading and an east/north track. Every speed change is a
raised-cosine ramp, so acceleration is continuous and its peak is the drawn value; every turn
happens at constant speed with its yaw rate ramped in and out, so lateral acceleration is
v * yaw_rate and stays under the planned bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gpsguard_tools.drive import F64

TRUTH_RATE_HZ = 100
TRUTH_DT_S = 1.0 / TRUTH_RATE_HZ
SEGMENT_KINDS = ("urban", "suburban", "highway")
LONG_STOP_S = 10.0
STANDSTILL_MPS = 1e-3
# After this long without a long stop, the next urban junction or suburban block is a red light:
# it keeps 20-minute drives at >= 4 standstills of >= 10 s (all of 2000 seeds checked).
FORCED_STOP_AFTER_S = 100.0
LANE_WIDTH_M = 3.5
# Largest jerk a speed ramp may have (m/s^3): small speed changes get stretched to respect it.
MAX_JERK_MPS3 = 2.5
# Target length of each segment type (minutes), for a 20-minute drive; shorter drives scale down.
SEGMENT_MINUTES = {"urban": (3.0, 5.0), "suburban": (2.0, 3.5), "highway": (4.0, 7.0)}
SEGMENT_ORDER = ("urban", "suburban", "highway", "suburban")


@dataclass(frozen=True)
class Interval:
    """A labelled span of the drive, seconds since the drive start."""

    kind: str
    start_s: float
    end_s: float


@dataclass
class Truth:
    """The true motion at 100 Hz; ``t_s`` is seconds since the drive start (k / 100)."""

    t_s: F64
    speed_mps: F64
    yaw_rate_rps_cw: F64
    heading_rad: F64
    east_m: F64
    north_m: F64
    segments: list[Interval]

    @property
    def accel_mps2(self) -> F64:
        """Longitudinal acceleration, m/s^2."""
        return np.gradient(self.speed_mps, TRUTH_DT_S)

    @property
    def lateral_accel_mps2(self) -> F64:
        """Lateral (centripetal) acceleration, m/s^2, positive to the right."""
        return self.speed_mps * self.yaw_rate_rps_cw

    def standstills(self) -> list[Interval]:
        """Every span with the vehicle at rest (true speed below 1 mm/s)."""
        return _runs(self.speed_mps < STANDSTILL_MPS, "standstill")

    def moving_stretches(self, min_speed_mps: float = 5.0, min_s: float = 40.0) -> list[Interval]:
        """Spans of at least ``min_s`` seconds with true speed >= ``min_speed_mps``."""
        runs = _runs(self.speed_mps >= min_speed_mps, "moving")
        return [r for r in runs if r.end_s - r.start_s >= min_s]


def _runs(mask: np.ndarray, kind: str) -> list[Interval]:
    """Maximal runs of True in a 100 Hz mask, as intervals in seconds."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return [Interval(kind, int(s) / TRUTH_RATE_HZ, int(e) / TRUTH_RATE_HZ)
            for s, e in zip(starts, ends, strict=True)]


def _samples(duration_s: float) -> int:
    return max(1, round(duration_s * TRUTH_RATE_HZ))


def _raised_cosine(n: int) -> F64:
    """0 -> 1 over n samples (the last one exactly 1), zero slope at both ends."""
    return (1.0 - np.cos(np.pi * np.arange(1, n + 1) / n)) / 2.0


def _arc_yaw(heading_change_rad: float, peak_rps: float, ramp_s: float) -> F64:
    """Yaw-rate profile (rad/s) of a turn: ramp in, hold ``peak_rps``, ramp out."""
    angle = abs(heading_change_rad)
    plateau_s = angle / peak_rps - ramp_s
    if plateau_s < 0.0:
        ramp_s, plateau_s = angle / peak_rps, 0.0
    ramp = _raised_cosine(_samples(ramp_s))
    profile = np.concatenate((ramp, np.ones(round(plateau_s * TRUTH_RATE_HZ)), ramp[::-1]))
    # Scale so the turn's heading change is exact despite rounding to whole samples.
    scaled: F64 = profile * (heading_change_rad / (profile.sum() * TRUTH_DT_S))
    return scaled


def _lane_change_yaw(speed_mps: float, lateral_m: float, duration_s: float) -> F64:
    """Yaw rate (rad/s) of a sinusoidal-acceleration lane change; net heading change is zero."""
    n = _samples(duration_s)
    t = (np.arange(n) + 0.5) * TRUTH_DT_S
    lateral_accel = 2.0 * np.pi * lateral_m / duration_s**2 * np.sin(2.0 * np.pi * t / duration_s)
    yaw: F64 = lateral_accel / speed_mps
    return yaw - float(yaw.mean())


class _Builder:
    """Appends 100 Hz true speed (m/s) and yaw rate (rad/s, cw +) one manoeuvre at a time."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.speed_mps = 0.0
        self.n = 0
        self.last_long_stop_s = 0.0
        self._speed: list[F64] = []
        self._yaw: list[F64] = []

    @property
    def time_s(self) -> float:
        return self.n / TRUTH_RATE_HZ

    def arrays(self) -> tuple[F64, F64]:
        return np.concatenate(self._speed), np.concatenate(self._yaw)

    def _append(self, speed: F64, yaw: F64) -> None:
        self._speed.append(speed)
        self._yaw.append(yaw)
        self.n += len(speed)
        self.speed_mps = float(speed[-1])

    def hold(self, duration_s: float) -> None:
        """Keep the current speed, straight ahead."""
        n = _samples(duration_s)
        self._append(np.full(n, self.speed_mps), np.zeros(n))

    def change_speed(self, target_mps: float, peak_accel_mps2: float) -> None:
        """Raised-cosine speed ramp, peak |acceleration| <= ``peak_accel_mps2``, jerk limited.

        The ramp lasts max(pi/2 dv/a, pi sqrt(dv / (2 j))): the peak acceleration of a
        raised cosine is pi/2 dv/T and its peak jerk pi^2/2 dv/T^2.
        """
        dv = target_mps - self.speed_mps
        if abs(dv) < 1e-6:
            return
        duration_s = max(np.pi / 2.0 * abs(dv) / peak_accel_mps2,
                         np.pi * math.sqrt(abs(dv) / (2.0 * MAX_JERK_MPS3)))
        ramp = _raised_cosine(_samples(duration_s))
        self._append(self.speed_mps + dv * ramp, np.zeros(len(ramp)))

    def accelerate(self, target_mps: float) -> None:
        """Speed up (<= 2.4 m/s^2 peak, less at highway speeds) or brake (<= 3.2 m/s^2)."""
        if target_mps > self.speed_mps:
            gentle = target_mps > 15.0
            peak = self.rng.uniform(0.7, 1.5) if gentle else self.rng.uniform(1.2, 2.4)
        else:
            peak = self.rng.uniform(1.2, 3.2)
        self.change_speed(target_mps, peak)

    def stop(self, dwell_s: float) -> None:
        """Brake to rest and stand still for ``dwell_s`` seconds."""
        self.accelerate(0.0)
        self.hold(dwell_s)
        if dwell_s >= LONG_STOP_S:
            self.last_long_stop_s = self.time_s

    def turn(self, heading_change_rad: float, radius_m: float, ramp_s: float) -> None:
        """Turn at the current speed (> 0) on an arc of ``radius_m``; + = right."""
        if self.speed_mps <= 0.0:
            raise ValueError("a turn needs the vehicle moving")
        yaw = _arc_yaw(heading_change_rad, self.speed_mps / radius_m, ramp_s)
        self._append(np.full(len(yaw), self.speed_mps), yaw)

    def lane_change(self, duration_s: float, to_right: bool) -> None:
        """Move one lane over in ``duration_s`` at the current speed."""
        yaw = _lane_change_yaw(self.speed_mps, LANE_WIDTH_M, duration_s)
        self._append(np.full(len(yaw), self.speed_mps), yaw if to_right else -yaw)

    def curve(self, radius_range_m: tuple[float, float], angle_range_deg: tuple[float, float],
              lateral_mps2: tuple[float, float], ramp_range_s: tuple[float, float]) -> None:
        """Slow down if needed for the drawn lateral acceleration, then follow a curve."""
        rng = self.rng
        radius = rng.uniform(*radius_range_m)
        v_max = math.sqrt(rng.uniform(*lateral_mps2) * radius)
        if self.speed_mps > v_max:
            self.accelerate(v_max)
        angle = math.radians(rng.uniform(*angle_range_deg)) * rng.choice((-1.0, 1.0))
        self.turn(angle, radius, rng.uniform(*ramp_range_s))

    def junction_turn(self, radius_range_m: tuple[float, float]) -> None:
        """A 90-degree turn at a junction, at most 2.6 m/s^2 lateral, at >= 2.5 m/s."""
        rng = self.rng
        radius = rng.uniform(*radius_range_m)
        v_turn = math.sqrt(rng.uniform(1.5, 2.6) * radius)
        if self.speed_mps < v_turn:  # pulling away from a stop: turn a little slower
            v_turn = max(2.5, v_turn * rng.uniform(0.6, 1.0))
        self.accelerate(v_turn)
        self.turn(math.pi / 2.0 * rng.choice((-1.0, 1.0)), radius, rng.uniform(1.0, 1.8))

    def overdue_for_stop(self) -> bool:
        return self.time_s - self.last_long_stop_s > FORCED_STOP_AFTER_S


def _urban_block(b: _Builder) -> None:
    """One city block: pull up to 30-50 km/h, cruise, then a junction."""
    rng = b.rng
    b.accelerate(rng.uniform(30.0, 50.0) / 3.6)
    b.hold(rng.uniform(4.0, 20.0))
    if rng.random() < 0.15:  # traffic ahead: slow down for a moment
        b.accelerate(rng.uniform(10.0, 25.0) / 3.6)
        b.hold(rng.uniform(1.0, 5.0))
    event = rng.choice(("stop", "stop_turn", "turn", "through"), p=(0.3, 0.2, 0.3, 0.2))
    if b.overdue_for_stop():
        b.stop(rng.uniform(LONG_STOP_S, 60.0))
    elif event in ("stop", "stop_turn"):
        b.stop(rng.uniform(5.0, 60.0))
    if event in ("stop_turn", "turn"):
        b.junction_turn((8.0, 25.0))


def _suburban_block(b: _Builder) -> None:
    """Arterial road at 45-70 km/h: curves, the odd junction and traffic light."""
    rng = b.rng
    red_light = rng.random() < 0.2
    if b.overdue_for_stop():
        b.stop(rng.uniform(LONG_STOP_S, 45.0))
    elif red_light:
        b.stop(rng.uniform(5.0, 45.0))
    b.accelerate(rng.uniform(45.0, 70.0) / 3.6)
    b.hold(rng.uniform(5.0, 30.0))
    event = rng.choice(("curve", "turn", "through"), p=(0.5, 0.2, 0.3))
    if event == "curve":
        b.curve((60.0, 400.0), (15.0, 90.0), (1.2, 2.5), (1.5, 3.5))
    elif event == "turn":
        b.junction_turn((12.0, 30.0))


def _highway_block(b: _Builder) -> None:
    """Freeway at 80-120 km/h: lane changes, long curves, speed changes."""
    rng = b.rng
    b.accelerate(rng.uniform(80.0, 120.0) / 3.6)
    b.hold(rng.uniform(8.0, 45.0))
    event = rng.choice(("lane_change", "curve", "speed"), p=(0.4, 0.35, 0.25))
    if event == "lane_change":
        b.lane_change(rng.uniform(4.0, 8.0), bool(rng.random() < 0.5))
    elif event == "curve":
        b.curve((300.0, 1500.0), (10.0, 60.0), (1.0, 2.0), (3.0, 6.0))
    # "speed": the next block's accelerate() changes to a new cruise speed.


_BLOCKS = {"urban": _urban_block, "suburban": _suburban_block, "highway": _highway_block}


def _plan_route(rng: np.random.Generator, duration_s: float) -> tuple[F64, F64, list[Interval]]:
    """True speed and yaw rate (100 Hz, >= duration_s long) and the segments driven."""
    b = _Builder(rng)
    b.hold(rng.uniform(5.0, 20.0))  # parked at the start
    b.last_long_stop_s = b.time_s
    scale = min(1.0, max(0.35, duration_s / 1200.0))
    segments: list[Interval] = []
    while b.time_s <= duration_s:
        kind = SEGMENT_ORDER[len(segments) % len(SEGMENT_ORDER)]
        start_s = 0.0 if not segments else b.time_s
        end_target_s = b.time_s + rng.uniform(*SEGMENT_MINUTES[kind]) * 60.0 * scale
        while b.time_s < end_target_s:
            _BLOCKS[kind](b)
        segments.append(Interval(kind, start_s, b.time_s))
    speed, yaw = b.arrays()
    return speed, yaw, segments


def cumulative_integral(x: F64) -> F64:
    """Running trapezoidal integral of a 100 Hz signal, starting at 0."""
    steps = (x[1:] + x[:-1]) * (TRUTH_DT_S / 2.0)
    return np.concatenate(([0.0], np.cumsum(steps)))


def simulate_truth(rng: np.random.Generator, minutes: float, start_heading_deg: float) -> Truth:
    """The true 100 Hz motion of a ``minutes``-long drive starting at rest at (0, 0).

    ``start_heading_deg`` is the compass heading (clockwise from north) at the start. The
    arrays hold round(minutes * 6000) + 1 samples, t_s = 0 ... minutes * 60.
    """
    n = round(minutes * 60.0 * TRUTH_RATE_HZ) + 1
    duration_s = (n - 1) * TRUTH_DT_S
    speed, yaw, segments = _plan_route(rng, duration_s)
    speed, yaw = speed[:n], yaw[:n]
    heading = math.radians(start_heading_deg) + cumulative_integral(yaw)
    clipped = [Interval(s.kind, s.start_s, min(s.end_s, duration_s))
               for s in segments if s.start_s < duration_s]
    return Truth(
        t_s=np.arange(n, dtype=np.float64) / TRUTH_RATE_HZ,
        speed_mps=speed,
        yaw_rate_rps_cw=yaw,
        heading_rad=heading,
        east_m=cumulative_integral(speed * np.sin(heading)),
        north_m=cumulative_integral(speed * np.cos(heading)),
        segments=clipped,
    )
