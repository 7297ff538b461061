"""gpsguard demo: the daemon on a virtual bus and a pty GPS, replaying a built-in drive with
the four attacks scripted in, faster than real time. Prints events as they happen and a table."""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
from dataclasses import asdict
from pathlib import Path

from gpsguard.commands.argtypes import positive_float
from gpsguard.commands.output import write_json
from gpsguard_tools.demo import DEMO_MINUTES, DEMO_SEED, Outcome, run_demo


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--speed", type=positive_float, default=10.0,
                        help="times faster than real time (default 10)")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for the fault log, config and plot (default: a new temp folder)")
    parser.add_argument("--json-out", type=Path, default=None, metavar="PATH",
                        help="write the table as JSON to PATH")


def run(args: argparse.Namespace) -> int:
    out = args.out or Path(tempfile.mkdtemp(prefix="gpsguard-demo-"))
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(logging.Formatter("%(message)s"))
    logger = logging.getLogger("gpsguard")
    logger.handlers[:] = [handler]
    logger.setLevel(logging.WARNING)
    print(f"gpsguard demo: built-in drive (synth seed {DEMO_SEED}, {DEMO_MINUTES:.0f} min, "
          f"hdd-like), {args.speed:g}x real time; writing to {out}", flush=True)
    result = run_demo(out, args.speed)
    outcomes, false_alarms, facts = result.outcomes, result.false_alarms, result.facts
    print()
    print(_table(outcomes))
    print(f"\nfalse alarms: {false_alarms}; {facts['frames']} CAN frames and {facts['epochs']} "
          f"GPS epochs replayed; {facts['status_frames']} STATUS and {facts['alert_frames']} "
          f"ALERT frames seen on the bus")
    plot = _plot_first_event(Path(facts["fault_dir"]), out)
    if plot:
        print(f"plot of the first event: {plot}")
    print(f"fault log: {facts['fault_dir']}")
    if args.json_out:
        write_json(args.json_out, {"attacks": [_json(o) for o in outcomes],
                                   "false_alarms": false_alarms})
    return 0


def _json(o: Outcome) -> dict[str, object]:
    d = asdict(o)
    return {k: d[k] for k in ("type", "onset_s", "detected_s", "delay_s", "type_correct",
                              "detected_as")}


def _table(outcomes: list[Outcome]) -> str:
    rows = ["attack        injected at  detected at   delay   type right?",
            "------------  -----------  -----------  ------  -----------"]
    for o in outcomes:
        detected = "missed" if o.detected_s is None else f"{o.detected_s:9.1f} s"
        delay = "" if o.delay_s is None else f"{o.delay_s:4.1f} s"
        right = "yes" if o.type_correct else f"no ({o.detected_as})"
        rows.append(f"{o.type:<12}  {o.onset_s:9.1f} s  {detected:>11}  {delay:>6}  {right}")
    return "\n".join(rows)


def _plot_first_event(fault_dir: Path, out: Path) -> Path | None:
    from gpsguard.commands.faults import plot_event
    from gpsguard.faultlog import group_events, read_log

    events = group_events(read_log(fault_dir).records)
    if not events:
        return None
    event_id, event = next(iter(events.items()))
    return plot_event(event, fault_dir, out / f"{event_id}.png")
