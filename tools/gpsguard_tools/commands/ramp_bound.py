"""gpsguard ramp-bound: how early any detector could flag each ramped attack (see ramp_bound)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from gpsguard.commands.argtypes import non_negative_int, positive_int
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
    parser.add_argument("--json", type=Path, default=None, help="also write every run here")


def run(args: argparse.Namespace) -> int:
    paths = hdd.list_sessions(args.sessions)
    bounds = []
    for index, path in enumerate(paths):
        bounds += session_bounds(path, index, args.attacks, args.repeats, args.seed)
    table = summary(bounds)
    print(f"matched-filter level z = {noise_z():.2f} (1 false alarm per hour at 10 epochs/s)")
    print("| attack | runs | earliest flag, median (s) | noise | crawl | missed epochs / run "
          "| best sensitivity | best accuracy |")
    print("|---|---|---|---|---|---|---|---|")
    for kind, s in table.items():
        crawl = "–" if s["median_crawl_delay_s"] is None else f"{s['median_crawl_delay_s']:.2f}"
        print(f"| {kind} | {s['runs']} | {s['median_delay_s']:.2f} | "
              f"{s['median_noise_delay_s']:.2f} | {crawl} | {s['mean_missed_epochs']:.1f} | "
              f"{100 * s['best_sensitivity']:.2f} | {100 * s['best_accuracy']:.3f} |")
    if args.json:
        args.json.write_text(json.dumps({"summary": table,
                                         "runs": [dataclasses.asdict(b) for b in bounds]},
                                        indent=1))
    return 0
