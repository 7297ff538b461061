"""Sensor models for synthetic drives: CAN speedometer and yaw rate, and two GPS profiles.

Each error parameter is drawn once per session from the ranges below (see
docs/synthetic-drives.md); the draws are returned as dataclasses so the session can record them.
Sensors read the 100 Hz truth of :mod:`gpsguard_tools.vehicle`, interpolated linearly at each
sample's true time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gpsguard.core.geo import EARTH_RADIUS_M, LocalFrame
from gpsguard_tools.drive import F64
from gpsguard_tools.vehicle import Interval, Truth, cumulative_integral

CAN_PERIOD_S = 0.01
CAN_JITTER_SIGMA_S = (0.0008, 0.0012)
# Jitter is clipped to +-4 ms so consecutive CAN samples stay >= 2 ms apart and in order.
CAN_JITTER_CLIP_S = 0.004
SPEED_SCALE_ERROR = (0.005, 0.03)
SPEED_ZERO_BELOW_KMH = (0.8, 1.2)
SPEED_LAG_S = (0.020, 0.050)
SPEED_NOISE_SIGMA_KMH = (0.04, 0.06)
SPEED_DECIMALS = 2  # 0.01 km/h
YAW_BIAS_DPS = (0.05, 0.5)
YAW_DRIFT_SIGMA_DPS = (0.03, 0.07)
YAW_DRIFT_TAU_S = (180.0, 600.0)
YAW_NOISE_SIGMA_DPS = (0.08, 0.12)
YAW_SCALE_ERROR = (0.005, 0.015)
YAW_DECIMALS = 2  # 0.01 deg/s
YAW_DRIFT_STEP_S = 1.0
RTK_WHITE_SIGMA_M = (0.01, 0.03)
CONSUMER_MARKOV_SIGMA_M = (0.5, 3.0)
CONSUMER_MARKOV_TAU_S = (30.0, 120.0)
CONSUMER_WHITE_SIGMA_M = (0.2, 0.4)
MULTIPATH_PER_URBAN_MINUTE = 0.4
MULTIPATH_JUMP_M = (2.0, 10.0)
MULTIPATH_DURATION_S = (1.0, 5.0)
OUTAGE_DURATION_S = (10.0, 120.0)
OUTAGE_MARGIN_S = 3.0
OUTAGE_KINDS = ("highway", "suburban")


@dataclass(frozen=True)
class CanTiming:
    """Sample timing of the two 100 Hz CAN streams (s)."""

    period_s: float
    jitter_sigma_s: float
    jitter_clip_s: float
    speed_phase_s: float
    yaw_phase_s: float


@dataclass(frozen=True)
class SpeedometerErrors:
    """vel.csv errors: reading = (1 + scale_error) * true speed lag_s ago + noise, km/h."""

    scale_error: float
    lag_s: float
    noise_sigma_kmh: float
    zero_below_kmh: float
    quantum_kmh: float


@dataclass(frozen=True)
class YawRateErrors:
    """yaw.csv errors (deg/s): (1 + scale_error) * truth + bias + drift + noise."""

    bias_dps: float
    drift_sigma_dps: float
    drift_tau_s: float
    noise_sigma_dps: float
    scale_error: float
    quantum_dps: float


@dataclass(frozen=True)
class GpsErrors:
    """rtk_pos.csv errors (m per axis, east and north independent); None = not in this profile."""

    profile: str
    rate_hz: int
    white_sigma_m: float
    markov_sigma_m: float | None
    markov_tau_s: float | None


@dataclass(frozen=True)
class Multipath:
    """An urban multipath jump: the fix is off by (east_m, north_m) during ``span``."""

    span: Interval
    east_m: float
    north_m: float


def _sign(rng: np.random.Generator) -> float:
    return float(rng.choice((-1.0, 1.0)))


def draw_can_timing(rng: np.random.Generator) -> CanTiming:
    """Per-session CAN timing: jitter sigma and each stream's phase in its 10 ms period."""
    return CanTiming(CAN_PERIOD_S, float(rng.uniform(*CAN_JITTER_SIGMA_S)), CAN_JITTER_CLIP_S,
                     float(rng.uniform(0.0, CAN_PERIOD_S)), float(rng.uniform(0.0, CAN_PERIOD_S)))


def draw_speedometer_errors(rng: np.random.Generator) -> SpeedometerErrors:
    """Per-session speedometer errors; the scale error is always an over-reading."""
    return SpeedometerErrors(
        scale_error=float(rng.uniform(*SPEED_SCALE_ERROR)),
        lag_s=float(rng.uniform(*SPEED_LAG_S)),
        noise_sigma_kmh=float(rng.uniform(*SPEED_NOISE_SIGMA_KMH)),
        zero_below_kmh=float(rng.uniform(*SPEED_ZERO_BELOW_KMH)),
        quantum_kmh=10.0**-SPEED_DECIMALS,
    )


def draw_yaw_rate_errors(rng: np.random.Generator) -> YawRateErrors:
    """Per-session yaw-rate errors; bias and scale error each get a random sign."""
    return YawRateErrors(
        bias_dps=float(rng.uniform(*YAW_BIAS_DPS)) * _sign(rng),
        drift_sigma_dps=float(rng.uniform(*YAW_DRIFT_SIGMA_DPS)),
        drift_tau_s=float(rng.uniform(*YAW_DRIFT_TAU_S)),
        noise_sigma_dps=float(rng.uniform(*YAW_NOISE_SIGMA_DPS)),
        scale_error=float(rng.uniform(*YAW_SCALE_ERROR)) * _sign(rng),
        quantum_dps=10.0**-YAW_DECIMALS,
    )


def draw_gps_errors(rng: np.random.Generator, profile: str) -> GpsErrors:
    """Per-session GPS errors of ``profile`` ("hdd-like" RTK at 100 Hz, or "consumer" 10 Hz)."""
    if profile == "hdd-like":
        return GpsErrors(profile, 100, float(rng.uniform(*RTK_WHITE_SIGMA_M)), None, None)
    if profile == "consumer":
        return GpsErrors(profile, 10, float(rng.uniform(*CONSUMER_WHITE_SIGMA_M)),
                         float(rng.uniform(*CONSUMER_MARKOV_SIGMA_M)),
                         float(rng.uniform(*CONSUMER_MARKOV_TAU_S)))
    raise ValueError(f"unknown GPS profile {profile!r}; expected 'hdd-like' or 'consumer'")


def gauss_markov(rng: np.random.Generator, n: int, dt_s: float, sigma: float,
                 tau_s: float) -> F64:
    """n samples of a stationary first-order Gauss-Markov process (exact discretisation).

    x[k] = phi x[k-1] + sigma sqrt(1 - phi^2) w[k], phi = exp(-dt/tau), x[0] ~ N(0, sigma^2).
    Vectorised in chunks short enough that phi^-chunk cannot overflow.
    """
    phi = math.exp(-dt_s / tau_s)
    innovations = rng.normal(0.0, sigma * math.sqrt(1.0 - phi * phi), n)
    innovations[0] = rng.normal(0.0, sigma)
    chunk = max(1, int(50.0 * tau_s / dt_s))
    out = np.empty(n)
    previous = 0.0
    for start in range(0, n, chunk):
        w = innovations[start:start + chunk]
        powers = phi ** np.arange(len(w))
        out[start:start + len(w)] = powers * (previous + np.cumsum(w / powers))
        previous = float(out[start + len(w) - 1]) * phi
    return out


def can_sample_times(rng: np.random.Generator, duration_s: float, phase_s: float,
                     timing: CanTiming) -> F64:
    """True sample times (s since the drive start) of one jittered 100 Hz CAN stream."""
    n = int((duration_s - phase_s) / timing.period_s) + 1
    jitter = np.clip(rng.normal(0.0, timing.jitter_sigma_s, n),
                     -timing.jitter_clip_s, timing.jitter_clip_s)
    t_s = phase_s + np.arange(n) * timing.period_s + jitter
    return t_s[(t_s >= 0.0) & (t_s <= duration_s)]


def read_speedometer(rng: np.random.Generator, truth: Truth, t_s: F64,
                     errors: SpeedometerErrors) -> F64:
    """Speedometer readings (km/h) at true sample times ``t_s`` (s since the drive start)."""
    delayed_mps = np.interp(t_s - errors.lag_s, truth.t_s, truth.speed_mps)
    clean_kmh = delayed_mps * 3.6 * (1.0 + errors.scale_error)
    noisy = clean_kmh + rng.normal(0.0, errors.noise_sigma_kmh, len(t_s))
    reading = np.round(np.maximum(noisy, 0.0), SPEED_DECIMALS)
    # Wheel-speed sensors see nothing at a crawl: the bus reads exactly 0.
    return np.where(clean_kmh < errors.zero_below_kmh, 0.0, reading)


def read_yaw_rate(rng: np.random.Generator, truth: Truth, t_s: F64,
                  errors: YawRateErrors) -> F64:
    """Yaw-rate readings (deg/s, positive = clockwise) at true sample times ``t_s``."""
    true_dps = np.degrees(np.interp(t_s, truth.t_s, truth.yaw_rate_rps_cw))
    # The drift is slow (tau of minutes): simulate it at 1 Hz and interpolate.
    n_drift = int(truth.t_s[-1] / YAW_DRIFT_STEP_S) + 2
    drift = gauss_markov(rng, n_drift, YAW_DRIFT_STEP_S, errors.drift_sigma_dps,
                         errors.drift_tau_s)
    drift_at = np.interp(t_s, np.arange(n_drift) * YAW_DRIFT_STEP_S, drift)
    noise = rng.normal(0.0, errors.noise_sigma_dps, len(t_s))
    measured = (1.0 + errors.scale_error) * true_dps + errors.bias_dps + drift_at + noise
    return np.round(measured, YAW_DECIMALS)


def track_lat_lon(truth: Truth, origin_lat_deg: float, origin_lon_deg: float) -> tuple[F64, F64]:
    """True latitude/longitude (deg) of the 100 Hz track, starting at the origin.

    Latitude is the local frame's. Longitude integrates each step's east displacement with its
    own latitude's scale, not the origin's: a fixed cos(origin latitude) would stretch east steps
    by ~0.1 % per 10 km driven north, a spurious GPS speed error.
    """
    lat, _ = LocalFrame(origin_lat_deg, origin_lon_deg).to_lat_lon(0.0, truth.north_m)
    east_rate = truth.speed_mps * np.sin(truth.heading_rad)
    lon_rate = east_rate / (EARTH_RADIUS_M * np.cos(np.radians(lat)))
    return lat, origin_lon_deg + np.degrees(cumulative_integral(lon_rate))


def offset_lat_lon(lat_deg: F64, lon_deg: F64, east_m: F64,
                   north_m: F64) -> tuple[F64, F64]:
    """Points moved by small local east/north offsets (m)."""
    lat = lat_deg + np.degrees(north_m / EARTH_RADIUS_M)
    lon = lon_deg + np.degrees(east_m / (EARTH_RADIUS_M * np.cos(np.radians(lat_deg))))
    return lat, lon


def gps_epochs(start_cs: int, n_truth: int, rate_hz: int) -> tuple[np.ndarray, F64]:
    """Truth indices and unix times (s) of the fixes: whole multiples of 1/rate_hz seconds.

    ``start_cs`` is the drive's start as whole centiseconds since the epoch; truth sample k is
    at (start_cs + k) / 100 s.
    """
    step = 100 // rate_hz
    first = (-start_cs) % step
    index = np.arange(first, n_truth, step)
    return index, ((start_cs + index) // step) / float(rate_hz)


def _pick_in(rng: np.random.Generator, spans: list[Interval], length_s: float) -> float | None:
    """Start of a ``length_s`` window inside one of ``spans`` (chosen by length), or None."""
    room = np.array([s.end_s - s.start_s - length_s for s in spans])
    # Weight by room to spare, plus 1 s so a span that fits exactly can still be chosen.
    weight = np.where(room >= 0.0, room + 1.0, 0.0)
    if weight.sum() <= 0.0:
        return None
    i = int(rng.choice(len(spans), p=weight / weight.sum()))
    return spans[i].start_s + float(rng.uniform(0.0, room[i]))


def plan_outages(rng: np.random.Generator, segments: list[Interval],
                 minutes: float) -> list[Interval]:
    """Tunnel outages on highway/suburban segments: one, plus Poisson(minutes/20 - 1) more."""
    spans = [Interval(s.kind, s.start_s + OUTAGE_MARGIN_S, s.end_s - OUTAGE_MARGIN_S)
             for s in segments if s.kind in OUTAGE_KINDS]
    count = 1 + int(rng.poisson(max(0.0, minutes / 20.0 - 1.0)))
    outages: list[Interval] = []
    for _ in range(count):
        longest = max((s.end_s - s.start_s for s in spans), default=0.0)
        length = min(float(rng.uniform(*OUTAGE_DURATION_S)), longest)
        start = _pick_in(rng, spans, length) if length >= OUTAGE_DURATION_S[0] else None
        if start is None:
            break
        outages.append(Interval("tunnel", start, start + length))
        spans = _cut(spans, outages[-1])
    return sorted(outages, key=lambda o: o.start_s)


def _cut(spans: list[Interval], hole: Interval) -> list[Interval]:
    """``spans`` minus ``hole`` widened by the outage margin (keeps outages apart)."""
    out = []
    for s in spans:
        out.append(Interval(s.kind, s.start_s, min(s.end_s, hole.start_s - OUTAGE_MARGIN_S)))
        out.append(Interval(s.kind, max(s.start_s, hole.end_s + OUTAGE_MARGIN_S), s.end_s))
    return [s for s in out if s.end_s > s.start_s]


def plan_multipath(rng: np.random.Generator, segments: list[Interval]) -> list[Multipath]:
    """Urban multipath jumps: Poisson(0.4 per urban minute), 2-10 m, 1-5 s each."""
    urban = [s for s in segments if s.kind == "urban"]
    urban_minutes = sum(s.end_s - s.start_s for s in urban) / 60.0
    events = []
    for _ in range(int(rng.poisson(MULTIPATH_PER_URBAN_MINUTE * urban_minutes))):
        length = float(rng.uniform(*MULTIPATH_DURATION_S))
        start = _pick_in(rng, urban, length)
        if start is None:
            continue
        size = float(rng.uniform(*MULTIPATH_JUMP_M))
        bearing = float(rng.uniform(0.0, 2.0 * np.pi))
        events.append(Multipath(Interval("multipath", start, start + length),
                                size * math.sin(bearing), size * math.cos(bearing)))
    return sorted(events, key=lambda e: e.span.start_s)


def rtk_error_m(rng: np.random.Generator, n: int, errors: GpsErrors) -> tuple[F64, F64]:
    """East and north errors (m) of n RTK fixes: white noise only."""
    return (rng.normal(0.0, errors.white_sigma_m, n), rng.normal(0.0, errors.white_sigma_m, n))


def consumer_error_m(rng: np.random.Generator, fix_t_s: F64, errors: GpsErrors,
                     multipath: list[Multipath]) -> tuple[F64, F64]:
    """East and north errors (m) of consumer fixes at ``fix_t_s`` (10 Hz, s since start)."""
    if errors.markov_sigma_m is None or errors.markov_tau_s is None:
        raise ValueError(f"GPS profile {errors.profile!r} has no Gauss-Markov error")
    n, dt_s = len(fix_t_s), 1.0 / errors.rate_hz
    east = gauss_markov(rng, n, dt_s, errors.markov_sigma_m, errors.markov_tau_s)
    north = gauss_markov(rng, n, dt_s, errors.markov_sigma_m, errors.markov_tau_s)
    east += rng.normal(0.0, errors.white_sigma_m, n)
    north += rng.normal(0.0, errors.white_sigma_m, n)
    for event in multipath:
        during = (fix_t_s >= event.span.start_s) & (fix_t_s < event.span.end_s)
        east[during] += event.east_m
        north[during] += event.north_m
    return east, north


def outside(t_s: F64, spans: list[Interval]) -> np.ndarray:
    """Mask of times not inside any of ``spans``."""
    keep = np.ones(len(t_s), dtype=bool)
    for span in spans:
        keep &= (t_s < span.start_s) | (t_s > span.end_s)
    return keep

