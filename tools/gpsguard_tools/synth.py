"""Synthetic drives in HDD units: a seeded vehicle truth read by modelled CAN and GPS sensors.

``synthesize_drive(seed, minutes, profile)`` is a pure function of its arguments: the seed feeds
one ``numpy.random.default_rng``, split into independent child streams for the session start,
the route, the CAN sensors and the GPS. The route and CAN data of a seed are therefore the same in
every profile; only the GPS differs, and in the ``phone`` profile also the yaw-rate sensor (a MEMS
gyro drawn from the same stream in the same order). See docs/synthetic-drives.md for the models
and ranges. ``as_logged`` turns a drive into what a logger records of it: fix times jittered by
receive latency, positions rounded to a grid.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gpsguard import __version__
from gpsguard_tools import hdd, jitter, phone_sensors, sensors
from gpsguard_tools.drive import F64, Drive
from gpsguard_tools.vehicle import LONG_STOP_S, TRUTH_RATE_HZ, Interval, Truth, simulate_truth

PROFILES = ("hdd-like", "consumer", "phone")
GENERATOR = f"gpsguard synth {__version__}"
START_UNIX_BASE_S = 1491846065.0  # 2017-04-10, as in the HDD release
START_OFFSET_MAX_S = 90 * 86_400.0
ORIGIN_LAT_DEG = 37.39  # Mountain View, CA
ORIGIN_LON_DEG = -122.05
ORIGIN_SPREAD_DEG = (0.03, 0.04)  # +- lat, +- lon: about +-3.3 km each way
SESSION_SEED_STRIDE = 1000


@dataclass(frozen=True)
class _Start:
    """Where and when a drive begins: whole centiseconds since the epoch, origin, heading."""

    start_cs: int
    origin_lat_deg: float
    origin_lon_deg: float
    heading_deg: float

    @property
    def start_unix_s(self) -> float:
        return self.start_cs / 100.0


@dataclass
class _TruthTrack:
    """The true motion of a drive and its true 100 Hz latitude/longitude (deg)."""

    start: _Start
    truth: Truth
    lat_deg: F64
    lon_deg: F64


def _streams(seed: int) -> list[np.random.Generator]:
    """Independent generators for: start, route, CAN sensors, GPS, the logger's receive times.

    ``spawn`` keys each child by its index, so the first four are those of a four-way split.
    """
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return np.random.default_rng(seed).spawn(5)


def _draw_start(rng: np.random.Generator) -> _Start:
    offset_cs = int(rng.integers(0, round(START_OFFSET_MAX_S * 100)))
    return _Start(
        start_cs=round(START_UNIX_BASE_S * 100) + offset_cs,
        origin_lat_deg=ORIGIN_LAT_DEG + float(rng.uniform(-1.0, 1.0)) * ORIGIN_SPREAD_DEG[0],
        origin_lon_deg=ORIGIN_LON_DEG + float(rng.uniform(-1.0, 1.0)) * ORIGIN_SPREAD_DEG[1],
        heading_deg=float(rng.uniform(0.0, 360.0)),
    )


def _simulate_truth(seed: int, minutes: float) -> _TruthTrack:
    """The truth behind ``synthesize_drive(seed, minutes, ...)`` (either profile)."""
    if not (math.isfinite(minutes) and minutes > 0.0):
        raise ValueError(f"minutes must be a positive number, got {minutes}")
    start_rng, route_rng, *_ = _streams(seed)
    start = _draw_start(start_rng)
    truth = simulate_truth(route_rng, minutes, start.heading_deg)
    lat, lon = sensors.track_lat_lon(truth, start.origin_lat_deg, start.origin_lon_deg)
    return _TruthTrack(start, truth, lat, lon)


def _span(interval: Interval, start_unix_s: float, **extra: Any) -> dict[str, Any]:
    """An interval as metadata: seconds since the drive start and unix seconds."""
    return {
        **extra,
        "start_s": round(interval.start_s, 3),
        "end_s": round(interval.end_s, 3),
        "start_unix_s": round(start_unix_s + interval.start_s, 3),
        "end_unix_s": round(start_unix_s + interval.end_s, 3),
    }


def _can_streams(rng: np.random.Generator, truth: Truth,
                 profile: str) -> tuple[list[F64], dict[str, Any]]:
    """[speed_t, speed_kmh, yaw_t, yaw_dps_cw] (times s since start) and their error draws."""
    timing = sensors.draw_can_timing(rng)
    speedometer = sensors.draw_speedometer_errors(rng)
    yaw = (phone_sensors.draw_mems_yaw_errors(rng) if profile == "phone"
           else sensors.draw_yaw_rate_errors(rng))
    duration_s = float(truth.t_s[-1])
    speed_t = sensors.can_sample_times(rng, duration_s, timing.speed_phase_s, timing)
    yaw_t = sensors.can_sample_times(rng, duration_s, timing.yaw_phase_s, timing)
    speed_kmh = sensors.read_speedometer(rng, truth, speed_t, speedometer)
    yaw_dps = sensors.read_yaw_rate(rng, truth, yaw_t, yaw)
    drawn = {"can_timing": asdict(timing), "speedometer": asdict(speedometer),
             "yaw_rate": asdict(yaw)}
    return [speed_t, speed_kmh, yaw_t, yaw_dps], drawn


def _gps_stream(rng: np.random.Generator, track: _TruthTrack, profile: str,
                minutes: float) -> tuple[list[F64], dict[str, Any]]:
    """[unix times, lat, lon] of the fixes and the GPS error draws and events."""
    if profile == "phone":
        return _phone_gps_stream(rng, track)
    errors = sensors.draw_gps_errors(rng, profile)
    truth, start_unix_s = track.truth, track.start.start_unix_s
    index, unix_t = sensors.gps_epochs(track.start.start_cs, len(truth.t_s), errors.rate_hz)
    fix_t = truth.t_s[index]
    outages: list[Interval] = []
    multipath: list[sensors.Multipath] = []
    if profile == "consumer":
        outages = sensors.plan_outages(rng, truth.segments, minutes)
        multipath = sensors.plan_multipath(rng, truth.segments)
        east, north = sensors.consumer_error_m(rng, fix_t, errors, multipath)
    else:
        east, north = sensors.rtk_error_m(rng, len(index), errors)
    lat, lon = sensors.offset_lat_lon(track.lat_deg[index], track.lon_deg[index], east, north)
    keep = sensors.outside(fix_t, outages)
    drawn = {
        "gps": asdict(errors),
        "gps_outages": [_span(o, start_unix_s) for o in outages],
        "gps_multipath": [_span(m.span, start_unix_s, east_m=round(m.east_m, 3),
                                north_m=round(m.north_m, 3)) for m in multipath],
    }
    return [unix_t[keep], lat[keep], lon[keep]], drawn


def _phone_gps_stream(rng: np.random.Generator,
                      track: _TruthTrack) -> tuple[list[F64], dict[str, Any]]:
    """The ``phone`` profile's fixes: 1 Hz, the receiver's filtered solution, no outage."""
    errors = phone_sensors.draw_phone_gps_errors(rng)
    truth = track.truth
    index, unix_t = sensors.gps_epochs(track.start.start_cs, len(truth.t_s), errors.rate_hz)
    east, north = phone_sensors.phone_error_m(rng, truth.east_m[index], truth.north_m[index],
                                              errors)
    lat, lon = sensors.offset_lat_lon(track.lat_deg[index], track.lon_deg[index], east, north)
    drawn = {"gps": asdict(errors), "gps_outages": [], "gps_multipath": []}
    return [unix_t, lat, lon], drawn


def _route_metadata(track: _TruthTrack) -> dict[str, Any]:
    """Session start, segments, standstills and long moving stretches, for attack injectors."""
    truth, start = track.truth, track.start
    return {
        "start_unix_s": start.start_unix_s,
        "duration_s": float(truth.t_s[-1]),
        "origin_lat_deg": start.origin_lat_deg,
        "origin_lon_deg": start.origin_lon_deg,
        "start_heading_deg": start.heading_deg,
        "truth_rate_hz": TRUTH_RATE_HZ,
        "segments": [_span(s, start.start_unix_s, type=s.kind) for s in truth.segments],
        "stops": [_span(s, start.start_unix_s, duration_s=round(s.end_s - s.start_s, 3))
                  for s in truth.standstills()],
        "long_stop_min_s": LONG_STOP_S,
        "moving_stretches": [_span(s, start.start_unix_s) for s in truth.moving_stretches()],
    }


def synthesize_drive(seed: int, minutes: float, profile: str = "hdd-like",
                     name: str | None = None) -> Drive:
    """A synthetic ``minutes``-long drive in HDD units (km/h, deg/s clockwise, degrees, unix s).

    Bit-identical for the same (seed, minutes, profile). ``profile`` is "hdd-like" (RTK GPS,
    100 Hz, cm noise), "consumer" (10 Hz, metre-level drifting error, multipath, tunnels) or
    "phone" (1 Hz, 3-10 m drifting error smoothed by the receiver's filter, a MEMS gyro).
    Every drawn error parameter and the route summary are in ``drive.metadata``.
    """
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; expected one of {PROFILES}")
    track = _simulate_truth(seed, minutes)
    _, _, can_rng, gps_rng, _ = _streams(seed)
    (speed_t, speed_kmh, yaw_t, yaw_dps), can_drawn = _can_streams(can_rng, track.truth, profile)
    (gps_t, lat, lon), gps_drawn = _gps_stream(gps_rng, track, profile, minutes)
    start_unix_s = track.start.start_unix_s
    metadata = {
        "generator": GENERATOR,
        "profile": profile,
        "seed": int(seed),
        "minutes": float(minutes),
        **_route_metadata(track),
        "sensor_errors": {**can_drawn, "gps": gps_drawn["gps"]},
        "gps_outages": gps_drawn["gps_outages"],
        "gps_multipath": gps_drawn["gps_multipath"],
    }
    return Drive(
        name=name if name is not None else f"synth-{profile}-s{seed}",
        speed_t_s=start_unix_s + speed_t,
        speed_kmh=speed_kmh,
        yaw_t_s=start_unix_s + yaw_t,
        yaw_rate_dps_cw=yaw_dps,
        gps_t_s=gps_t,
        lat_deg=lat,
        lon_deg=lon,
        metadata=metadata,
    )


def as_logged(drive: Drive, jitter_max_s: float | None = None,
              quantum_deg: float | None = None) -> Drive:
    """The drive as a logger records it: each fix stamped off its epoch by receive latency
    (``jitter.jitter_fixes``: normal, σ = 0.4 ``jitter_max_s``, clipped to ± ``jitter_max_s``)
    and latitude/longitude rounded to multiples of ``quantum_deg``; None leaves either as is.

    Seeded by the drive's own seed (its fifth stream), so the same drive is logged the same way.
    Recorded in ``metadata["receive_times"]`` and ``metadata["position_quantum_deg"]``.
    """
    if jitter_max_s is not None:
        rng = _streams(int(drive.metadata["seed"]))[4]
        sd_s = jitter_max_s * jitter.JITTER_SD_S / jitter.JITTER_MAX_S
        drive = jitter.jitter_fixes(drive, rng, sd_s, jitter_max_s)
    if quantum_deg is not None:
        drive = dataclasses.replace(
            drive, lat_deg=phone_sensors.quantize_deg(drive.lat_deg, quantum_deg),
            lon_deg=phone_sensors.quantize_deg(drive.lon_deg, quantum_deg),
            metadata={**drive.metadata, "position_quantum_deg": float(quantum_deg)})
    return drive


def session_seed(seed: int, index: int) -> int:
    """Seed of session ``index`` (0-based, < 1000) of a batch: seed * 1000 + index."""
    if not 0 <= index < SESSION_SEED_STRIDE:
        raise ValueError(f"session index must be in 0..{SESSION_SEED_STRIDE - 1}, got {index}")
    return seed * SESSION_SEED_STRIDE + index


def synthesize_sessions(out_dir: Path, sessions: int, minutes: float, profile: str, seed: int,
                        progress: Callable[[int], None] | None = None,
                        jitter_max_s: float | None = None,
                        quantum_deg: float | None = None) -> list[Path]:
    """Write ``sessions`` drives as HDD sessions ``<out_dir>/<profile>-s<seed>-<i:03d>/``.

    Session i is ``synthesize_drive(seed * 1000 + i, minutes, profile)``, so batches with
    different seeds never share a session (at most 1000 sessions per batch). ``progress`` is
    called after each session with the number of sessions written so far; ``jitter_max_s`` and
    ``quantum_deg`` log each drive as ``as_logged`` does. Returns the session folders in order.
    """
    if not 0 <= sessions <= SESSION_SEED_STRIDE:
        raise ValueError(f"sessions must be in 0..{SESSION_SEED_STRIDE}, got {sessions}")
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; expected one of {PROFILES}")
    written = []
    for i in range(sessions):
        session_dir = Path(out_dir) / f"{profile}-s{seed}-{i:03d}"
        drive = as_logged(synthesize_drive(session_seed(seed, i), minutes, profile,
                                           name=session_dir.name), jitter_max_s, quantum_deg)
        hdd.write_drive(drive, session_dir)
        written.append(session_dir)
        if progress is not None:
            progress(i + 1)
    return written
