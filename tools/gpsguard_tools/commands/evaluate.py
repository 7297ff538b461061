"""gpsguard evaluate: the paper's Table 2 protocol, every detector row, report + ROC plot."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from gpsguard.commands.argtypes import non_negative_int, positive_float, positive_int
from gpsguard_tools import attacks, hdd
from gpsguard_tools.evaluate import bundled_profile, default_jobs, default_setup, evaluate
from gpsguard_tools.prepare import refuse_sessions
from gpsguard_tools.progress import bar
from gpsguard_tools.report import build_report, write_report


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sessions", nargs="+", help="HDD sessions to attack (not used to train "
                        "or calibrate)")
    parser.add_argument("--model", type=Path, default=None,
                        help="MLP (default: the one bundled for the sessions' profile)")
    parser.add_argument("--calibration", type=Path, default=None,
                        help="calibration file (default: the one bundled for the sessions' "
                        "profile)")
    parser.add_argument("--profile", default=None,
                        help="profile name for the report (default: from the sessions)")
    parser.add_argument("--repeats", type=positive_int, default=5, help="runs per session and attack")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed of the attack draws")
    parser.add_argument("--attacks", nargs="+", choices=attacks.ATTACK_KINDS, default=None,
                        help="attack types (default: all)")
    parser.add_argument("--drift-mps", type=positive_float, default=None,
                        help="fix slow-drift's rate in m/s (default: drawn from 0.1-1)")
    parser.add_argument("--report-dir", type=Path, required=True, help="where to write reports")
    parser.add_argument("--jobs", type=positive_int, default=default_jobs(),
                        help="worker processes (default: the usable cores)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    sessions = hdd.list_sessions(args.sessions)
    if args.drift_mps is not None and not args.drift_mps > 0:
        raise SystemExit(f"gpsguard evaluate: --drift-mps must be positive, got {args.drift_mps}")
    profile = args.profile or _profile_of(sessions)
    setup = default_setup(args.model, args.calibration, args.repeats, args.seed, args.attacks,
                          args.drift_mps, bundled_profile(profile))
    print(f"model {setup.model_path}, calibration {setup.calibration_path}")
    n_tasks = len(sessions) * (len(setup.attack_kinds) + 1)
    with bar(n_tasks, "evaluating", "task", args.quiet) as progress:
        results, seconds = evaluate(sessions, setup, args.jobs, lambda: progress.update(1))
    fixes = [c for r in results for c in r.fixes]
    for counts in fixes:
        print(counts.summary())
    refuse_sessions(fixes)
    command = "gpsguard " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    report = build_report(results, profile, [s.name for s in sessions], setup.attack_kinds,
                          seconds, {"repeats": args.repeats, "seed": args.seed, "jobs": args.jobs,
                                    "drift_mps": args.drift_mps,
                                    "model": str(setup.model_path),
                                    "calibration": str(setup.calibration_path),
                                    "command": command,
                                    "fixes": {c.session: {
                                        "read": c.read, "placed": c.placed,
                                        "dropped": c.dropped, "judged": c.judged}
                                        for c in fixes}})
    write_report(report, results, args.report_dir)
    print((args.report_dir / "report.md").read_text())
    print(f"wrote {args.report_dir}/report.json, report.md, roc.png")
    return 0


def _profile_of(sessions: list[Path]) -> str:
    profiles = set()
    for s in sessions:
        profiles.add(str(hdd.read_metadata(s).get("profile", "unknown")))
    return ",".join(sorted(profiles))
