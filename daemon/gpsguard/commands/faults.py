"""gpsguard faults: list, show and plot the events in a fault log (docs/fault-log.md).

``plot`` is the one action that needs matplotlib; it imports it inside the action, so the
runtime never loads it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.faultlog import FREEZE_DIR, Event, group_events, read_log

DEFAULT_DIR = Path("/var/log/gpsguard")
DAY_S = 86_400.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="faults_action", metavar="ACTION", required=True)
    listing = actions.add_parser("list", help="one line per event")
    show = actions.add_parser("show", help="an event's records and freeze-frame files")
    plot = actions.add_parser("plot", help="GPS track vs dead reckoning, error vs threshold (PNG)")
    for p in (listing, show, plot):
        p.add_argument("--dir", type=Path, default=DEFAULT_DIR,
                       help=f"fault log folder (default {DEFAULT_DIR})")
    for p in (show, plot):
        p.add_argument("event_id", help="event id, or a unique prefix of one")
    plot.add_argument("--out", type=Path, default=None, help="PNG to write (default <event id>.png)")
    plot.add_argument("--dbc", type=Path, default=None,
                      help="DBC that decodes the freeze frame (default: the one the record names)")


def run(args: argparse.Namespace) -> int:
    try:
        _check_readable(args.dir)
        contents = read_log(args.dir)
        if contents.unreadable:
            print(f"gpsguard faults: skipped {contents.unreadable} unreadable line(s) in {args.dir}",
                  file=sys.stderr)
        events = group_events(contents.records)
        if args.faults_action == "list":
            print(format_table(events.values()) if events else f"no fault events in {args.dir}")
            return 0
        event = find_event(events, args.event_id)
        if args.faults_action == "show":
            print(format_event(event, args.dir))
            return 0
        out = plot_event(event, args.dir, args.out or Path(f"{event.event_id}.png"), args.dbc)
        print(out)
        return 0
    except ModuleNotFoundError as exc:
        print(f"gpsguard faults: {args.faults_action} needs {exc.name}; "
              "install with: pip install 'gpsguard[tools]'", file=sys.stderr)
        return 1
    except (OSError, LookupError, ValueError) as exc:
        print(f"gpsguard faults: {exc}", file=sys.stderr)
        return 1


def _check_readable(directory: Path) -> None:
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: no such folder")
    if not os.access(directory, os.R_OK | os.X_OK):
        raise PermissionError(f"{directory}: cannot read it (the log is group gpsguard, mode 0640)")


def find_event(events: dict[str, Event], wanted: str) -> Event:
    """The event with id ``wanted``, or the only one whose id starts with it."""
    if wanted in events:
        return events[wanted]
    matches = [e for e in events if e.startswith(wanted)]
    if len(matches) != 1:
        raise LookupError(f"no event {wanted!r}" if not matches
                          else f"{wanted!r} is ambiguous: {', '.join(matches)}")
    return events[matches[0]]


def format_table(events: Any) -> str:
    rows = [("EVENT ID", "TIME (UTC)", "TYPE", "MAX SCORE", "DURATION")]
    for e in events:
        onset = e.onset or {}
        score = e.max_score
        duration = (e.clear or {}).get("duration_s")
        rows.append((e.event_id, str(onset.get("time_utc", "?")), str(onset.get("attack_type", "?")),
                     "?" if score is None else f"{score:.2f}",
                     f"{duration:.1f} s" if isinstance(duration, int | float) else "open"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                     for r in rows)


def format_event(event: Event, directory: Path) -> str:
    parts = [f"event {event.event_id}", "onset:", _pretty(event.onset),
             "clear:", _pretty(event.clear) if event.clear else "(still open, or the clear was lost)",
             f"samples: {len(event.samples)}", "freeze frame:"]
    for path in freeze_files(event, directory):
        size = f"{path.stat().st_size} bytes" if path.exists() else "missing"
        shown = path.relative_to(directory) if path.is_relative_to(directory) else path
        parts.append(f"  {shown}  {size}")
    return "\n".join(parts)


def _pretty(record: dict[str, Any] | None) -> str:
    return json.dumps(record, indent=2, sort_keys=True) if record else "(none)"


def freeze_files(event: Event, directory: Path) -> list[Path]:
    """The event's freeze-frame files as the onset names them (else ``freeze/<id>.*``)."""
    named = (event.onset or {}).get("freeze_frame") or {}
    if isinstance(named, dict) and named:
        return [directory / str(named[k]) for k in sorted(named)]
    return sorted((directory / FREEZE_DIR).glob(f"{event.event_id}.*"))


@dataclass(frozen=True)
class Fixes:
    """GPS fixes from NMEA: UTC time of day (s), latitude/longitude (deg), course (deg or NaN)."""

    tod_s: NDArray[np.float64]
    lat_deg: NDArray[np.float64]
    lon_deg: NDArray[np.float64]
    course_deg: NDArray[np.float64]


def parse_fixes(lines: list[str]) -> Fixes:
    """Valid RMC and GGA positions, one per time of day (RMC preferred); bad lines skipped."""
    import pynmea2

    by_time: dict[float, tuple[float, float, float]] = {}
    for line in lines:
        try:
            msg = pynmea2.parse(line.strip())
            kind = getattr(msg, "sentence_type", "")
            valid = ((kind == "RMC" and msg.status == "A")
                     or (kind == "GGA" and int(msg.gps_qual or 0) > 0))
            if not valid:
                continue
            ts = msg.timestamp
            tod = ts.hour * 3600 + ts.minute * 60 + ts.second + ts.microsecond / 1e6
            course = float(msg.true_course) if kind == "RMC" and msg.true_course else math.nan
            position = (float(msg.latitude), float(msg.longitude), course)
        except (pynmea2.ParseError, ValueError, AttributeError, TypeError):
            continue
        if kind == "RMC" or tod not in by_time:
            by_time[tod] = position
    times = sorted(by_time)
    columns = np.array([by_time[t] for t in times], dtype=np.float64).reshape(-1, 3)
    return Fixes(np.array(times, dtype=np.float64), columns[:, 0], columns[:, 1], columns[:, 2])


def dead_reckon(t_s: NDArray[np.float64], speed_mps: NDArray[np.float64],
                yaw_rate_rps: NDArray[np.float64],
                heading0_rad: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """East/north track (m, from 0, 0): Σ v·dt·(cos ψ, sin ψ), ψ = ψ0 + Σ r·dt.

    ψ is counter-clockwise from east, the yaw rate positive left; each step uses the
    values at its start.
    """
    dt = np.diff(t_s)
    psi = heading0_rad + np.concatenate([[0.0], np.cumsum(yaw_rate_rps[:-1] * dt)])
    step = speed_mps[:-1] * dt
    east = np.concatenate([[0.0], np.cumsum(step * np.cos(psi[:-1]))])
    north = np.concatenate([[0.0], np.cumsum(step * np.sin(psi[:-1]))])
    return east, north


def decode_motion(log_path: Path, dbc: Path, mapping: dict[str, Any]) -> tuple[
        NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(speed t, speed m/s, yaw t, yaw rate rad/s positive left) from a candump log."""
    import can
    import cantools

    from gpsguard.config import SPEED_UNITS, YAW_POSITIVE, YAW_RATE_UNITS

    try:
        db = cantools.database.load_file(dbc, strict=False)
    except cantools.database.Error as exc:
        raise ValueError(f"{dbc}: not a loadable DBC: {exc}") from exc
    speed, yaw = mapping["speed"], mapping["yaw_rate"]
    speed_msg = db.get_message_by_name(speed["message"])  # type: ignore[union-attr]
    yaw_msg = db.get_message_by_name(yaw["message"])  # type: ignore[union-attr]
    v_scale = SPEED_UNITS[speed["unit"]]
    r_scale = YAW_RATE_UNITS[yaw["unit"]] * YAW_POSITIVE[yaw.get("positive", "left")]
    speeds: list[tuple[float, float]] = []
    rates: list[tuple[float, float]] = []
    for msg in can.LogReader(str(log_path)):
        for target, message, signal, scale in ((speeds, speed_msg, speed["signal"], v_scale),
                                               (rates, yaw_msg, yaw["signal"], r_scale)):
            if msg.arbitration_id == message.frame_id:
                value = message.decode(bytes(msg.data), decode_choices=False)[signal]
                target.append((msg.timestamp, float(value) * scale))  # type: ignore[arg-type]
    sv = np.array(speeds, dtype=np.float64).reshape(-1, 2)
    yr = np.array(rates, dtype=np.float64).reshape(-1, 2)
    return sv[:, 0], sv[:, 1], yr[:, 0], yr[:, 1]


def _mapping_and_dbc(onset: dict[str, Any], dbc: Path | None) -> tuple[dict[str, Any], Path]:
    mapping = onset.get("can")
    if not isinstance(mapping, dict) or "speed" not in mapping or "yaw_rate" not in mapping:
        raise ValueError("the onset record has no 'can' mapping (speed/yaw_rate signals)")
    named = mapping.get("dbc")
    named_path = named.get("path") if isinstance(named, dict) else named
    if dbc is None:
        if not named_path or not Path(named_path).exists():
            raise ValueError(f"the record's DBC {named_path!r} is not here; pass --dbc")
        dbc = Path(named_path)
    return mapping, dbc


def _track(event: Event, directory: Path, dbc: Path | None) -> dict[str, Any]:
    """GPS and dead-reckoned tracks (east/north m from the first fix) for the plot."""
    from gpsguard.core.geo import LocalFrame

    onset = event.onset or {}
    files = {p.suffix: p for p in freeze_files(event, directory)}
    if ".nmea" not in files or not files[".nmea"].exists():
        raise ValueError(f"event {event.event_id} has no freeze-frame NMEA file")
    fixes = parse_fixes(files[".nmea"].read_text(encoding="ascii", errors="replace").splitlines())
    if fixes.tod_s.size == 0:
        raise ValueError(f"{files['.nmea']}: no valid RMC/GGA fix")
    frame = LocalFrame(float(fixes.lat_deg[0]), float(fixes.lon_deg[0]))
    gps_e, gps_n = frame.to_east_north(fixes.lat_deg, fixes.lon_deg)
    track: dict[str, Any] = {"gps": (gps_e, gps_n), "dr": None, "onset_en": None}
    fix = onset.get("gps_fix") or {}
    if isinstance(fix.get("lat_deg"), int | float) and isinstance(fix.get("lon_deg"), int | float):
        track["onset_en"] = frame.to_east_north(fix["lat_deg"], fix["lon_deg"])
    if ".log" in files and files[".log"].exists():
        mapping, dbc_path = _mapping_and_dbc(onset, dbc)
        vt, v, rt, r = decode_motion(files[".log"], dbc_path, mapping)
        start = _first_fix_on_can_clock(fixes, onset, vt)
        keep = vt >= start
        if keep.sum() >= 2:
            rate = np.interp(vt[keep], rt, r) if rt.size else np.zeros(int(keep.sum()))
            track["dr"] = dead_reckon(vt[keep], v[keep], rate, _initial_heading(fixes, gps_e, gps_n))
    return track


def _first_fix_on_can_clock(fixes: Fixes, onset: dict[str, Any], can_t: NDArray[np.float64]) -> float:
    """The first fix's time on the freeze frame's clock, tied through the onset record
    (its ``monotonic_s`` and its fix's UTC time of day); the first frame if it cannot be."""
    fix_tod = (onset.get("gps_fix") or {}).get("utc_time_s")
    onset_s = onset.get("monotonic_s")
    if not isinstance(fix_tod, int | float) or not isinstance(onset_s, int | float):
        return float(can_t[0]) if can_t.size else 0.0
    before_onset = (float(fix_tod) - float(fixes.tod_s[0]) + DAY_S / 2) % DAY_S - DAY_S / 2
    return float(onset_s) - before_onset


def _initial_heading(fixes: Fixes, east: NDArray[np.float64], north: NDArray[np.float64]) -> float:
    """ψ0 (rad, CCW from east): the first fix's course, else the direction to the first fix
    more than 1 m away."""
    if math.isfinite(fixes.course_deg[0]):
        return math.radians(90.0 - float(fixes.course_deg[0]))
    far = np.nonzero(np.hypot(east, north) > 1.0)[0]
    return math.atan2(float(north[far[0]]), float(east[far[0]])) if far.size else 0.0


def _error_series(event: Event) -> dict[str, Any]:
    """Displacement error and threshold over time (s from the onset), from the records."""
    onset = event.onset or {}
    t0 = onset.get("monotonic_s")
    if not isinstance(t0, int | float):
        t0 = 0.0
    records = [r for r in [event.onset, *event.samples, event.clear] if r]
    points = [(r["monotonic_s"] - t0, r.get("displacement_error_m"),
               r.get("threshold_m", (r.get("thresholds") or {}).get("displacement_m")))
              for r in records if isinstance(r.get("monotonic_s"), int | float)]
    points.sort(key=lambda p: p[0])
    clear_t = (event.clear or {}).get("monotonic_s")
    return {"t": [p[0] for p in points],
            "error": [math.nan if p[1] is None else p[1] for p in points],
            "threshold": [math.nan if p[2] is None else p[2] for p in points],
            "clear_s": clear_t - t0 if isinstance(clear_t, int | float) else None,
            "samples": len(event.samples)}


def plot_event(event: Event, directory: Path, out: Path, dbc: Path | None = None) -> Path:
    """Write the two-panel PNG for ``event``; returns ``out``."""
    from matplotlib.figure import Figure

    track = _track(event, directory, dbc)
    series = _error_series(event)
    fig = Figure(figsize=(11, 5), layout="constrained")
    ax_track, ax_err = fig.subplots(1, 2)
    ax_track.plot(*track["gps"], ".-", ms=3, label="GPS (freeze-frame NMEA)")
    if track["dr"] is not None:
        ax_track.plot(*track["dr"], "-", label="dead reckoning (freeze-frame CAN)")
    if track["onset_en"] is not None:
        ax_track.plot(*track["onset_en"], "r*", ms=12, label="onset")
    ax_track.set(xlabel="east (m)", ylabel="north (m)", title=f"track around {event.event_id}")
    ax_track.set_aspect("equal", adjustable="datalim")
    ax_track.legend(loc="best", fontsize="small")
    ax_err.plot(series["t"], series["error"], ".-", label="displacement error")
    ax_err.step(series["t"], series["threshold"], "--", where="post", label="threshold")
    ax_err.axvline(0.0, color="r", lw=1, label="onset")
    if series["clear_s"] is not None:
        ax_err.axvline(series["clear_s"], color="g", lw=1, label="clear")
    note = "" if series["samples"] else " (no sample records)"
    ax_err.set(xlabel="time from onset (s)", ylabel="m", title="displacement error" + note)
    ax_err.legend(loc="best", fontsize="small")
    fig.savefig(out, dpi=100)
    return out
