"""gpsguard synth: write synthetic drives in HDD format."""

from __future__ import annotations

import argparse
from pathlib import Path

from gpsguard.commands.argtypes import non_negative_int, positive_float, positive_int
from gpsguard.errors import CannotCreateError
from gpsguard_tools.progress import bar
from gpsguard_tools.synth import PROFILES, synthesize_sessions


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="folder to write sessions into")
    parser.add_argument("--sessions", type=positive_int, default=5, help="number of sessions (default 5)")
    parser.add_argument("--minutes", type=positive_float, default=20.0, help="minutes per session")
    parser.add_argument("--profile", choices=PROFILES, default="hdd-like",
                        help="sensor profile (default hdd-like)")
    parser.add_argument("--seed", type=non_negative_int, default=0,
                        help="batch seed; session i uses seed*1000+i (default 0)")
    parser.add_argument("--jitter-ms", type=positive_float, default=None,
                        help="stamp each fix off its epoch by receive latency, at most this many "
                        "ms (a logger's receive times; default: exact epochs)")
    parser.add_argument("--quantum-deg", type=positive_float, default=None,
                        help="round latitude and longitude to multiples of this (e.g. 1e-4: a "
                        "logger's 4 decimals; default: full precision)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CannotCreateError(f"cannot create {args.out}: {exc.strerror or exc}") from None
    with bar(args.sessions, "synthesising", "session", args.quiet) as progress:
        written = synthesize_sessions(args.out, args.sessions, args.minutes, args.profile,
                                      args.seed, progress=lambda _: progress.update(1),
                                      jitter_max_s=_seconds(args.jitter_ms),
                                      quantum_deg=args.quantum_deg)
    for path in written:
        print(path)
    return 0


def _seconds(ms: float | None) -> float | None:
    return None if ms is None else ms / 1000.0
