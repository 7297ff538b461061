"""gpsguard ramp-bound: how early any detector could flag each ramped attack (see ramp_bound)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

from gpsguard.commands.argtypes import non_negative_int, positive_int
from gpsguard.commands.output import add_json_arguments, write_json
from gpsguard_tools import hdd
from gpsguard_tools.ramp_bound import RAMPED, noise_z, session_bounds, summary


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sessions", type=Path, nargs="+",
                        help="HDD sessions, in evaluate's order (synthetic ones record their "
                             "speedometer's zero cut-off, which the stop bound needs)")
    parser.add_argument("--repeats", type=positive_int, default=5, help="runs per session and attack")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed of the attack draws")
    parser.add_argument("--attacks", nargs="+", choices=RAMPED, default=list(RAMPED),
                        help="ramped attacks to bound (default: all three)")
    add_json_arguments(parser, "the summary and every run")


def run(args: argparse.Namespace) -> int:
    paths = hdd.list_sessions(args.sessions)
    bounds = []
    for index, path in enumerate(paths):
        bounds += session_bounds(path, index, args.attacks, args.repeats, args.seed)
    table = summary(bounds)
    document = {"summary": table, "runs": [dataclasses.asdict(b) for b in bounds]}
    if args.json:
        print(json.dumps(document, indent=1))
    else:
        _print_table(table)
    if args.json_out:
        write_json(args.json_out, document, indent=1)
    return 0


def _print_table(table: dict[str, dict[str, Any]]) -> None:
    print(f"matched-filter level z = {noise_z():.2f} (1 false alarm per hour at 10 epochs/s)")
    print("| attack | runs | earliest flag, median (s) | noise | crawl | missed epochs / run "
          "| best sensitivity | best accuracy |")
    print("|---|---|---|---|---|---|---|---|")
    for kind, s in table.items():
        crawl = "–" if s["median_crawl_delay_s"] is None else f"{s['median_crawl_delay_s']:.2f}"
        print(f"| {kind} | {s['runs']} | {s['median_delay_s']:.2f} | "
              f"{s['median_noise_delay_s']:.2f} | {crawl} | {s['mean_missed_epochs']:.1f} | "
              f"{100 * s['best_sensitivity']:.2f} | {100 * s['best_accuracy']:.3f} |")
