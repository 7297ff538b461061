"""Replaying an HDD drive live: CAN speed/yaw-rate frames onto a bus, NMEA to a serial port.

Frames go out at their recorded times, NMEA (GGA + RMC) at the fixes' recorded times or
resampled onto a rate (``replay_track.py``), attacks (``attacks.py``) applied to the GPS
positions as they are written. Pacing uses absolute deadlines on the given clock, like
python-can's MessageSync: each event waits for ``start + (t_event − t_first) / speed`` of
real time, so waiting errors never accumulate.

A replayer that falls behind (a slow or overloaded machine) must not send what is overdue
in a burst where the receiver stamps frames itself: SocketCAN and real adapters stamp each
frame as it arrives, so a burst would squeeze the vehicle's signals in time against the GPS
epochs, which carry their own UTC — a drive the car never made, and a detector right to
alarm on it. With ``max_late_s`` set, a frame more than that behind its due time is skipped
instead (counted, and a run of them kept in ``ReplayStats.gaps``): the unit under test sees a gap
in the vehicle's signals, which it handles as one, and every frame it does receive is true.
Skipping frames is also what lets the replayer catch up. GPS epochs are written however late:
each carries its UTC, from which the daemon places it, so a late write cannot move it.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime

import can

from gpsguard.frames import FrameCodec
from gpsguard.runtime.clock import Clock
from gpsguard_tools.drive import Drive
from gpsguard_tools.nmea_writer import format_gga, format_gst, format_rmc
from gpsguard_tools.replay_track import NMEA_RESOLUTION_S, GpsTrack
from gpsguard_tools.replay_track import gps_track as gps_track


@dataclass(frozen=True)
class ReceiverOutput:
    """What the drive's receiver says of its own fixes: GGA's fix quality, and GST's σ."""

    fix_quality: int = 1
    """1: a GPS fix (SPS); 4: RTK fixed."""
    sigma_m: float | None = None
    """Its σ of latitude and longitude (m) in a GST after each GGA; None: no GST."""
    hdop: float = 0.8
    """GGA's horizontal dilution of precision."""
    satellites: int = 12
    """GGA's satellites in use."""


CONSUMER_RECEIVER = ReceiverOutput()
RTK_ALT_SIGMA_FACTOR = 2.0
"""An RTK receiver's vertical σ against its horizontal one (GST's altitude field)."""


def receiver_output(drive: Drive) -> ReceiverOutput:
    """How the drive's receiver reports itself. A synthetic RTK drive (``hdd-like``) is
    written as an RTK receiver writes it: fix quality 4 and a GST with its noise's σ; any
    other drive (a consumer receiver, a recording that does not say) as a plain GPS fix,
    quality 1 without GST, so that ``detector.profile = "auto"`` never takes it for RTK.
    A synthetic ``phone`` drive is a phone chipset's: quality 1, its drawn HDOP and satellites
    in GGA, and no GST (phone chipsets do not send it; docs/synthetic-drives.md)."""
    gps = drive.metadata.get("sensor_errors", {}).get("gps", {})
    if not isinstance(gps, dict):
        return CONSUMER_RECEIVER
    sigma = gps.get("white_sigma_m")
    if gps.get("profile") == "hdd-like" and isinstance(
            sigma, int | float) and math.isfinite(sigma) and sigma >= 0.0:
        return ReceiverOutput(4, float(sigma))
    hdop, satellites = gps.get("hdop"), gps.get("satellites")
    if gps.get("profile") == "phone" and isinstance(hdop, int | float) and math.isfinite(
            hdop) and hdop > 0.0 and isinstance(satellites, int) and 0 <= satellites <= 99:
        return ReceiverOutput(1, None, float(hdop), satellites)
    return CONSUMER_RECEIVER


def nmea_epoch(t_unix_s: float, lat: float, lon: float, speed_mps: float, course_deg: float,
               talker: str = "GP", receiver: ReceiverOutput = CONSUMER_RECEIVER) -> bytes:
    """GGA (then GST, if the receiver gives its σ) then RMC, as a receiver sends an epoch,
    stamped ``t_unix_s`` to the nearest 10 ms.

    A speed that is not finite (unknown) leaves RMC's speed field empty.
    """
    utc = datetime.fromtimestamp(round(t_unix_s / NMEA_RESOLUTION_S) * NMEA_RESOLUTION_S, tz=UTC)
    speed = speed_mps if math.isfinite(speed_mps) else None
    sigma = receiver.sigma_m
    gst = "" if sigma is None else format_gst(utc, sigma, sigma, RTK_ALT_SIGMA_FACTOR * sigma,
                                              talker=talker)
    return (format_gga(utc, lat, lon, talker=talker, quality=receiver.fix_quality,
                       hdop=receiver.hdop, satellites=receiver.satellites) + gst
            + format_rmc(utc, lat, lon, speed, course_deg, talker=talker)).encode("ascii")


@dataclass(order=True)
class Event:
    t_s: float
    order: int
    kind: str = field(compare=False)
    payload: object = field(compare=False)


def drive_events(drive: Drive, track: GpsTrack, codec: FrameCodec) -> Iterator[Event]:
    """Every frame and NMEA epoch of the drive, in time order (lazily)."""
    def speeds() -> Iterator[Event]:
        for t, v in zip(drive.speed_t_s, drive.speed_kmh, strict=True):
            yield Event(float(t), 0, "can", codec.speed_frame(float(v)))

    def yaws() -> Iterator[Event]:
        for t, w in zip(drive.yaw_t_s, drive.yaw_rate_dps_cw, strict=True):
            yield Event(float(t), 1, "can", codec.yaw_rate_frame(-float(w)))

    receiver = receiver_output(drive)

    def fixes() -> Iterator[Event]:
        for i in range(track.t_s.size):
            t = float(track.t_s[i])
            yield Event(t, 2, "nmea", nmea_epoch(t, float(track.lat_deg[i]), float(track.lon_deg[i]),
                                                 float(track.speed_mps[i]),
                                                 float(track.course_deg[i]),
                                                 receiver=receiver))

    return heapq.merge(speeds(), yaws(), fixes())


@dataclass
class ReplayStats:
    frames: int = 0
    epochs: int = 0
    late_s: float = 0.0
    """Largest lateness of an event behind its deadline (real seconds)."""
    send_errors: int = 0
    lateness: list[tuple[float, float]] = field(default_factory=list)
    """(event time from the start, lateness in real seconds) of one event per second of
    drive time: enough to measure drift over an hour in bounded memory."""
    skipped_frames: int = 0
    """Frames more than ``max_late_s`` overdue, not sent (``Replayer``)."""
    gaps: list[tuple[float, float]] = field(default_factory=list)
    """(first, last) frame time from the start of each run of consecutive skipped frames
    that spans ``GAP_MIN_S`` or more: a hole in the signals the unit under test may notice
    (a shorter one is interpolated over). At most ``MAX_GAPS`` are kept, then the last grows."""

    def gap(self, first_s: float, last_s: float) -> None:
        if last_s - first_s < GAP_MIN_S:
            return
        if len(self.gaps) >= MAX_GAPS:
            first_s = self.gaps.pop()[0]
        self.gaps.append((first_s, last_s))


GAP_MIN_S = 0.1
MAX_GAPS = 1000
MAX_LATE_S = 0.05
"""The default ``max_late_s`` where frames are stamped on arrival. A frame sent this late
moves the vehicle's signals 50 ms against the GPS: at 3 m/s² that is 0.15 m/s of speed, or
1.5 cm over a 0.1 s window, inside the calibrated noise. A replayer slower than real time
(10 % short of 200 frames a second) made the default detector alarm at a take-off without a
limit, and not with this one (tests/test_replay_late.py)."""


class Replayer:
    """Sends events on ``bus`` / ``write_gps`` at their times on ``clock`` (scaled by its rate)."""

    def __init__(self, bus: can.BusABC, write_gps: Callable[[bytes], object], clock: Clock,
                 progress: Callable[[ReplayStats, float], None] | None = None,
                 max_late_s: float | None = None) -> None:
        self.bus = bus
        self.write_gps = write_gps
        self.clock = clock
        self.progress = progress
        self.max_late_s = max_late_s
        """Skip a frame more than this behind its due time (real s; None: send it late)."""
        self.stats = ReplayStats()
        self._stopped = False

    def stop(self) -> None:
        self._stopped = True

    def run(self, events: Iterator[Event], start_clock_s: float, first_event_s: float) -> ReplayStats:
        """Replay; event time t is due when the clock reads ``start_clock_s + (t − first)``."""
        skipping: tuple[float, float] | None = None
        """The run of frames being skipped: (first, last) time from the start."""
        for event in events:
            if self._stopped:
                break
            due = start_clock_s + (event.t_s - first_event_s)
            wait = (due - self.clock.monotonic()) / self.clock.rate
            if wait > 0:
                time.sleep(wait)
            late = (self.clock.monotonic() - due) / self.clock.rate
            self.stats.late_s = max(self.stats.late_s, late)
            if event.kind == "can":
                if self.max_late_s is not None and late > self.max_late_s:
                    self.stats.skipped_frames += 1
                    t_rel = event.t_s - first_event_s
                    skipping = (skipping[0] if skipping else t_rel, t_rel)
                    continue
                if skipping is not None:
                    self.stats.gap(*skipping)
                    skipping = None
                msg = event.payload
                assert isinstance(msg, can.Message)
                # stamped with its due time: a late send must not squeeze the signal's timing
                msg.timestamp = due
                try:
                    self.bus.send(msg)
                    self.stats.frames += 1
                except can.CanError:
                    # the link went down (a bench engineer testing exactly that): count, go on
                    self.stats.send_errors += 1
            else:
                assert isinstance(event.payload, bytes)
                self.write_gps(event.payload)
                self.stats.epochs += 1
                if self.progress is not None:
                    self.progress(self.stats, event.t_s - first_event_s)
            self._sample_lateness(event.t_s - first_event_s, due)
        if skipping is not None:
            self.stats.gap(*skipping)
        return self.stats

    def _sample_lateness(self, t_rel_s: float, due: float) -> None:
        lateness = self.stats.lateness
        if not lateness or t_rel_s - lateness[-1][0] >= 1.0:
            lateness.append((t_rel_s, (self.clock.monotonic() - due) / self.clock.rate))
