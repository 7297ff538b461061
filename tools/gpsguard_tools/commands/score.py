"""gpsguard score: a bench run's candump capture against the replayer's labels."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from gpsguard.errors import BadInputError, NoInputError
from gpsguard_tools.score import Capture, score


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("captures", type=Path, nargs="+", help="candump -L logs (in order)")
    parser.add_argument("--labels", type=Path, required=True, help="replay --labels-out file")
    parser.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    for path in (*args.captures, args.labels):
        if not path.is_file():
            raise NoInputError(f"cannot read {path}: no such file")
    try:
        labels = json.loads(args.labels.read_text())
    except (ValueError, OSError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise BadInputError(f"{args.labels}: not a replay --labels-out file: {exc}") from None
    result = score(Capture.read(*args.captures), labels)
    if args.json:
        print(json.dumps(dataclasses.asdict(result), indent=2))
        return 0
    print(f"STATUS: {result.status_frames} frames, median period {result.status_median_period_s} s, "
          f"{result.status_crc_failures} CRC failures, {result.status_counter_lost} lost (counter)")
    print(f"ALERT: {result.alert_frames} frames, {result.alert_crc_failures} CRC failures")
    for a in result.attacks:
        detected = "missed" if a["detected_rel_s"] is None else (
            f"detected at {a['detected_rel_s']:.2f} s ({a['epochs_late']:.1f} epochs after the first "
            f"attacked epoch), type {'right' if a['type_correct'] else 'WRONG'}")
        print(f"{a['kind']} injected at {a['onset_rel_s']:.2f} s: {detected}")
    print(f"false alarms: {result.false_alarms}")
    return 0
