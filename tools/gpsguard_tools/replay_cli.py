"""Building a replay from the command line: sessions with attacks, or recorded logs.

``--attack TYPE[:onset=S,duration=S,magnitude=X]``: what is not given is drawn (seeded)
from the attack's documented ranges; onset is seconds from the session start, duration the
attack's length (ramp + hold; small-bias: its 101 steps always; drifts: how long the
position drifts before the offset is held), magnitude the deviation (deg, turn-by-turn),
target speed (m/s, stop), step per axis (m, small-bias), rate (m/s, slow-drift) or step
per GPS epoch (m, stealthy-drift). ``--drift-mps`` fixes slow-drift's rate for every
slow-drift request. stealthy-drift's step is 0.9 × the bundled calibration's ε0.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import can
import numpy as np

from gpsguard.errors import BadInputError
from gpsguard.frames import FrameCodec
from gpsguard_tools import attacks
from gpsguard_tools.drive import Drive
from gpsguard_tools.evaluate import attack_track
from gpsguard_tools.prepare import prepare_drive
from gpsguard_tools.replay import Event, drive_events
from gpsguard_tools.replay_track import (
    GpsTrack,
    TrackCounts,
    fix_order,
    fixes_in_order,
    gps_track,
)

LOG_SUFFIXES = (".log", ".asc", ".blf")


class ReplayArgumentError(BadInputError):
    """A --attack or input argument that cannot be used."""


def parse_attack(text: str) -> tuple[str, dict[str, float]]:
    kind, _, rest = text.partition(":")
    if kind not in attacks.ATTACK_KINDS:
        raise ReplayArgumentError(f"--attack {text}: unknown type {kind!r}; known: "
                                  f"{', '.join(attacks.ATTACK_KINDS)}")
    params: dict[str, float] = {}
    for part in filter(None, rest.split(",")):
        key, _, value = part.partition("=")
        if key not in ("onset", "duration", "magnitude"):
            raise ReplayArgumentError(f"--attack {text}: unknown parameter {key!r} "
                                      "(onset, duration, magnitude)")
        try:
            params[key] = float(value)
        except ValueError:
            raise ReplayArgumentError(f"--attack {text}: {key} must be a number") from None
    return kind, params


def plan_attacks(drive: Drive, requests: list[tuple[str, dict[str, float]]],
                 seed: int, drift_mps: float | None = None) -> list[attacks.AttackSpec]:
    """One AttackSpec per request, parameters given or drawn."""
    if not requests:
        return []
    track = attack_track(prepare_drive(fixes_in_order(drive)))
    t0 = float(track.epoch_t_s[0])
    specs = []
    for i, (kind, params) in enumerate(requests):
        rng = np.random.default_rng([seed, i])
        spec = _draw(kind, track, rng, drift_mps)
        if spec is None:
            raise ReplayArgumentError(f"--attack {kind}: the session has no eligible onset")
        specs.append(_override(spec, params, t0))
    return specs


def _draw(kind: str, track: attacks.Track, rng: np.random.Generator,
          drift_mps: float | None) -> attacks.AttackSpec | None:
    """draw_attack with the bundled calibration's small-bias-scaled step and ε0."""
    from gpsguard.artifacts import bundled_path, load_calibration, load_model
    from gpsguard_tools.evaluate import SCALED_RATIO

    cal = load_calibration(bundled_path("calibration.json"), load_model(bundled_path("model.npz")))
    return attacks.draw_attack(kind, track, rng, SCALED_RATIO * cal.displacement_threshold_m,
                               cal.epsilon_sigmas * cal.sigma0_m, drift_mps)


def attacked_track(drive: Drive, specs: list[attacks.AttackSpec],
                   rate_hz: float | None = None) -> GpsTrack:
    """The GPS to write with ``specs`` applied: every fix at its time, or resampled to ``rate_hz``.

    Attacks are defined on times: their offsets are computed at the recorded fixes (in time
    order) and move the fixes written, interpolated with them when resampling.
    """
    index = fix_order(drive.gps_t_s).index
    ordered = fixes_in_order(drive)
    oe = np.zeros(drive.gps_t_s.size)
    on = np.zeros(drive.gps_t_s.size)
    if specs:
        prepared = prepare_drive(ordered)
        still = attacks.still_at(attack_track(prepared), ordered.gps_t_s)
        for spec in specs:
            de, dn = attacks.offsets(spec, ordered.gps_t_s, prepared.gps_east_m,
                                     prepared.gps_north_m, still)
            oe[index], on[index] = oe[index] + de, on[index] + dn
    return gps_track(drive, rate_hz, (oe, on))


def labels_document(drive: Drive, specs: list[attacks.AttackSpec], track: GpsTrack,
                    rate_hz: float | None = None) -> dict[str, Any]:
    """Ground truth for a bench run: the attacks, every written epoch's labels, the fix counts."""
    clean = gps_track(drive, rate_hz)
    c_en, s_en = _en(drive, clean), _en(drive, track)
    has = np.ones(track.t_s.size, dtype=bool)
    labels = attacks.epoch_labels(c_en, s_en, has)
    t0 = float(track.t_s[0])
    return {
        "session": drive.name, "t0_unix_s": t0,
        "first_speed_frame_unix_s": float(drive.speed_t_s[0]),
        "gps_fixes": dataclasses.asdict(track.counts) if track.counts else None,
        "attacks": [{**dataclasses.asdict(s), "onset_rel_s": s.onset_s - t0,
                     "end_rel_s": s.end_s - t0} for s in specs],
        "epochs": [{"t_rel_s": round(float(t - t0), 3),
                    "utc": datetime.fromtimestamp(float(t), tz=UTC).isoformat(),
                    "attacked": bool(a), "offset": bool(o)}
                   for t, a, o in zip(track.t_s, labels.attacked, labels.offset, strict=True)],
    }


def _en(drive: Drive, track: GpsTrack) -> np.ndarray:
    from gpsguard.core.geo import LocalFrame

    frame = LocalFrame(float(drive.lat_deg[0]), float(drive.lon_deg[0]))
    e, n = frame.to_east_north(track.lat_deg, track.lon_deg)
    return np.stack([e, n], axis=1)


def session_events(drive: Drive, track: GpsTrack, codec: FrameCodec) -> Iterator[Event]:
    return drive_events(drive, track, codec)


def log_events(log_path: Path, nmea_path: Path | None,
               attack_requests: list[tuple[str, dict[str, float]]] | None = None,
               seed: int = 0, drift_mps: float | None = None
               ) -> tuple[list[Event], list[attacks.AttackSpec], TrackCounts | None]:
    """A recorded CAN log (candump .log, .asc, .blf) merged with an NMEA file by time.

    NMEA epochs are placed by their UTC time when the log's timestamps are unix times
    (our fixtures, a capture); otherwise (a freeze frame, stamped on the daemon's clock) the
    first NMEA epoch is placed at the first frame and the rest follow their UTC spacing.
    Each fix is written at its time, in time order, a repeated time once (the counts, None
    without an NMEA file). Attacks are applied to the recorded fixes (the vehicle's speed
    taken from their SOG).
    """
    import heapq

    try:
        frames = [Event(float(m.timestamp), 0, "can", m) for m in can.LogReader(str(log_path))]
    except (ValueError, can.CanError) as exc:  # a UnicodeDecodeError is a ValueError
        raise BadInputError(f"{log_path}: not a CAN log python-can can read "
                            f"({type(exc).__name__}: {exc})") from None
    if not frames:
        raise BadInputError(f"{log_path}: no frames")
    fixes = _nmea_fixes(nmea_path) if nmea_path else None
    specs: list[attacks.AttackSpec] = []
    nmea: list[tuple[float, bytes]] = []
    if fixes is not None:
        if frames[0].t_s < 1e9:
            fixes.t_s = fixes.t_s + (frames[0].t_s - fixes.t_s[0])
        specs = _plan_on_fixes(fixes, attack_requests or [], seed, drift_mps)
        nmea = _render(fixes, specs)
    events = list(heapq.merge(frames, [Event(t, 2, "nmea", d) for t, d in nmea]))
    return events, specs, fixes.counts if fixes is not None else None


def _nmea_fixes(path: Path) -> GpsTrack:
    """The file's valid fixes, with their UTC times as unix seconds."""
    from gpsguard.nmea import NmeaReader

    reader = NmeaReader()
    epochs = [e for e in reader.feed(path.read_bytes(), 0.0) + reader.flush(1e9)
              if e.valid and e.lat_deg is not None and e.lon_deg is not None]
    if not epochs:
        raise BadInputError(f"{path}: no valid NMEA fixes")
    t = []
    for e in epochs:
        day = e.utc_date or datetime(1970, 1, 1).date()
        t.append(datetime(day.year, day.month, day.day, tzinfo=UTC).timestamp()
                 + e.utc_time_s)
    order = fix_order(np.array(t))
    i = order.index
    counts = TrackCounts(len(epochs), i.size, order.duplicates, order.out_of_order)
    return GpsTrack(np.array(t)[i], np.array([e.lat_deg for e in epochs])[i],
                    np.array([e.lon_deg for e in epochs])[i],
                    np.array([e.speed_mps or 0.0 for e in epochs])[i],
                    np.array([e.course_deg or 0.0 for e in epochs])[i], counts)


def _plan_on_fixes(fixes: GpsTrack, requests: list[tuple[str, dict[str, float]]],
                   seed: int, drift_mps: float | None) -> list[attacks.AttackSpec]:
    if not requests:
        return []
    from gpsguard.core.geo import LocalFrame

    frame = LocalFrame(float(fixes.lat_deg[0]), float(fixes.lon_deg[0]))
    e, n = frame.to_east_north(fixes.lat_deg, fixes.lon_deg)
    course = np.arctan2(np.gradient(n), np.gradient(e))
    period = float(np.median(np.diff(fixes.t_s)))
    track = attacks.Track(fixes.t_s, fixes.speed_mps, course, max(0.1, period))
    specs = []
    for i, (kind, params) in enumerate(requests):
        spec = _draw(kind, _short_drive(track), np.random.default_rng([seed, i]), drift_mps)
        if spec is None:
            raise ReplayArgumentError(f"--attack {kind}: the recording has no eligible onset")
        specs.append(_override(spec, params, float(fixes.t_s[0])))
    return specs


def _short_drive(track: attacks.Track) -> attacks.Track:
    """A recording may be shorter than the lead-in the evaluation keeps: pad its ends."""
    pad_in = track.epoch_t_s[0] - attacks.LEAD_IN_S + track.epoch_s * np.arange(
        int(attacks.LEAD_IN_S / track.epoch_s))
    nan = np.full(pad_in.size, np.nan)
    return attacks.Track(np.concatenate([pad_in, track.epoch_t_s]),
                         np.concatenate([nan, track.speed_mps]),
                         np.concatenate([np.full(pad_in.size, track.course_rad[0]),
                                         track.course_rad]), track.epoch_s)


def _override(spec: attacks.AttackSpec, params: dict[str, float], t0: float) -> attacks.AttackSpec:
    if "onset" in params:
        spec = dataclasses.replace(spec, onset_s=t0 + params["onset"])
    if "duration" in params and not spec.kind.startswith("small-bias"):
        if params["duration"] <= 0:
            raise ReplayArgumentError(f"--attack {spec.kind}: duration must be positive")
        spec = dataclasses.replace(spec, hold_s=max(0.0, params["duration"] - spec.ramp_s))
    if "magnitude" in params:
        if spec.kind in attacks.DRIFT_ATTACKS and params["magnitude"] <= 0:
            raise ReplayArgumentError(f"--attack {spec.kind}: magnitude must be positive")
        spec = dataclasses.replace(spec, magnitude=params["magnitude"])
    return spec


def _render(fixes: GpsTrack, specs: list[attacks.AttackSpec]) -> list[tuple[float, bytes]]:
    from gpsguard.core.geo import LocalFrame
    from gpsguard_tools.replay import nmea_epoch

    frame = LocalFrame(float(fixes.lat_deg[0]), float(fixes.lon_deg[0]))
    e, n = frame.to_east_north(fixes.lat_deg, fixes.lon_deg)
    for spec in specs:
        de, dn = attacks.offsets(spec, fixes.t_s, e, n)
        e, n = e + de, n + dn
    lat, lon = frame.to_lat_lon(e, n)
    return [(float(t), nmea_epoch(float(t), float(a), float(o), float(v), float(c), talker="GN"))
            for t, a, o, v, c in zip(fixes.t_s, lat, lon, fixes.speed_mps, fixes.course_deg,
                                     strict=True)]


def write_labels(path: Path, document: dict[str, Any]) -> None:
    path.write_text(json.dumps(document, indent=1) + "\n")


def is_log(path: Path) -> bool:
    return path.suffix.lower() in LOG_SUFFIXES

