"""gpsguard faults: list, show and plot the events in a fault log (docs/fault-log.md).

``--json`` prints JSON on stdout, ``--json-out PATH`` writes it to a file. ``plot`` is the
one action that needs matplotlib; it imports it inside the action, so the runtime never
loads it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from gpsguard.core.alarm import AlarmState
from gpsguard.faultlog import Event, group_events, read_log
from gpsguard.faultlog.plot import plot_event
from gpsguard.faultlog.summary import summarize

__all__ = ["add_arguments", "plot_event", "run"]

DEFAULT_DIR = Path("/var/log/gpsguard")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="faults_action", metavar="ACTION", required=True)
    listing = actions.add_parser("list", help="one line per event")
    show = actions.add_parser("show", help="an event's summary: times, peaks against thresholds, "
                                           "why it cleared, freeze-frame files")
    plot = actions.add_parser("plot", help="track vs dead reckoning, errors and scores against "
                                           "their thresholds, the alarm (PNG)")
    for p in (listing, show, plot):
        p.add_argument("--dir", type=Path, default=DEFAULT_DIR,
                       help=f"fault log folder (default {DEFAULT_DIR})")
    for p in (show, plot):
        p.add_argument("event_id", help="event id, or a unique prefix of one")
    for p, what in ((listing, "the list"), (show, "the event: summary and records")):
        p.add_argument("--json", action="store_true", help=f"print {what} as JSON on stdout")
        p.add_argument("--json-out", type=Path, metavar="PATH", help=f"write {what} as JSON to PATH")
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
            return _emit(args, [list_entry(e, args.dir) for e in events.values()],
                         format_table(events.values(), args.dir) if events
                         else f"no fault events in {args.dir}")
        event = find_event(events, args.event_id)
        if args.faults_action == "show":
            summary = summarize(event, args.dir)
            return _emit(args, {"summary": summary, "onset": event.onset, "clear": event.clear,
                                "samples": event.samples}, format_summary(summary))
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


def _emit(args: argparse.Namespace, data: Any, text: str) -> int:
    """Print ``text``, or ``data`` as JSON (``--json``), and/or write it (``--json-out``)."""
    encoded = json.dumps(data, indent=2, sort_keys=True)
    if args.json_out is not None:
        args.json_out.write_text(encoded + "\n", encoding="utf-8")
    if args.json:
        print(encoded)
    elif args.json_out is None:
        print(text)
    return 0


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


def list_entry(event: Event, directory: Path) -> dict[str, Any]:
    """One event of ``faults list --json``."""
    summary = summarize(event, directory)
    entry = {k: summary[k] for k in ("event_id", "onset_utc", "attack_type", "max_score",
                                     "duration_s", "open")}
    entry["unverified"] = summary["alarm_state"]["clear"] == AlarmState.UNVERIFIED.value
    return entry


def format_table(events: Iterable[Event], directory: Path) -> str:
    rows = [("EVENT ID", "TIME (UTC)", "TYPE", "MAX SCORE", "DURATION")]
    for e in events:
        entry = list_entry(e, directory)
        score, duration = entry["max_score"], entry["duration_s"]
        rows.append((e.event_id, entry["onset_utc"] or "?", entry["attack_type"] or "?",
                     "?" if score is None else f"{score:.2f}",
                     "open" if duration is None else
                     f"{duration:.1f} s{', then unverified' if entry['unverified'] else ''}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                     for r in rows)


def _metres(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f} m"


def _lasted(s: dict[str, Any]) -> str:
    if s["duration_s"] is not None:
        return f"{s['duration_s']:.1f} s"
    if s["open"]:
        covered = s["last_record_s"]
        return "open" + ("" if covered is None else f" ({covered:.1f} s of records so far)")
    return "-"


def _peak_lines(peaks: dict[str, Any]) -> list[str]:
    lines = []
    error = peaks.get("displacement_error_m")
    if error:
        value, threshold = error["value"], error["threshold_m"]
        times = f" ({value / threshold:.1f}×)" if threshold else ""
        lines.append(f"  peak displacement error  {value:.2f} m at {error['at_s']:+.1f} s; "
                     f"static threshold {_metres(threshold)}{times}, "
                     f"adaptive bound μ + ε {_metres(error['mu_plus_epsilon_m'])} "
                     f"(ε {_metres(error['epsilon_m'])})")
    consistency = peaks.get("consistency_score")
    if consistency:
        lines.append(f"  peak consistency score   {consistency['value']:.2f} at "
                     f"{consistency['at_s']:+.1f} s (threshold 1)")
    return lines or ["  peaks                    - (no errors recorded)"]


def _states(states: dict[str, str | None]) -> str:
    """The alarm machine's state at the onset and at the clear (core/alarm.py's names)."""
    onset, clear = states["onset"], states["clear"]
    if onset is None and clear is None:
        return "- (not recorded)"
    unverified = (" (ended without the GPS coming back: the dead-reckoned track could no "
                  "longer tell it from its own drift)"
                  if clear == AlarmState.UNVERIFIED.value else "")
    return f"{onset or '-'} at onset, {clear or '-'} at clear{unverified}"


def format_summary(s: dict[str, Any]) -> str:
    """``faults show``'s text: a few lines an engineer reads top to bottom."""
    position = s["position"]
    latched = {True: "yes: the consistency horizons hold the alarm", False: "no",
               None: "-"}[s["latched"]]
    score = s["max_score"]
    unclear = "- (still open, or the clear was lost)" if s["open"] else "-"
    lines = [f"event {s['event_id']}: {s['attack_type'] or 'type not recorded'}"
             f"{', OPEN' if s['open'] else ''}",
             f"  onset (UTC)              {s['onset_utc'] or '- (onset record lost)'}",
             f"  clear (UTC)              {s['clear_utc'] or unclear}",
             f"  duration                 {_lasted(s)}",
             "  position at onset        " + ("-" if position is None else
                                              f"{position['lat_deg']:.6f}, {position['lon_deg']:.6f}"),
             f"  latched at onset         {latched}",
             f"  alarm state              {_states(s['alarm_state'])}",
             f"  max per-epoch score      {'-' if score is None else f'{score:.2f}'} (threshold 1)",
             *_peak_lines(s["peaks"]),
             f"  cleared because          {s['cleared_because'] or '-'}",
             f"  sample records           {s['samples']}",
             "  freeze frame" + ("" if s["freeze_frame"] else "             - (none named)")]
    for entry in s["freeze_frame"]:
        size = "missing" if entry["bytes"] is None else f"{entry['bytes']} bytes"
        lines.append(f"    {entry['path']}  {size}")
    return "\n".join(lines)
