"""Hash every Verdict of every detector row over evaluate's protocol: a refactor's check.

    python -m gpsguard_tools.verdict_hash SESSIONS... --out hashes.json [--repeats 2]
    python -m gpsguard_tools.verdict_hash SESSIONS... --out after.json --compare before.json

Each (session, attack, repeat, row) run of ``gpsguard evaluate`` (the same attack draws, the
same monitors) gets one SHA-256 over its verdicts, in two parts: ``judgement`` (the
per-epoch errors, scores and types, and the consistency figures) and ``alarm`` (whether the
fix raised the alarm, and its type). ``--compare`` lists every run whose hash differs and
exits 1 if any does, so a change meant to keep behaviour shows where it did not.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gpsguard.core.monitor import Verdict
from gpsguard_tools import attacks, hdd
from gpsguard_tools.evaluate import (
    CLEAN,
    EvalSetup,
    Rows,
    _session,
    attack_track,
    bundled_profile,
    default_setup,
)
from gpsguard_tools.prepare import epoch_fixes, monitor_verdicts

JUDGEMENT_FIELDS = (
    "t_s", "attack", "score", "displacement_error_m", "speed_error_mps", "epsilon_m",
    "deviation_m", "static", "gps_speed_mps", "sensor_speed_mps", "gps_en", "predicted_en",
    "heading_known", "standstill_offset_m", "standstill_motion_m", "consistency_score",
    "consistency_residual_m", "consistency_horizon_s", "consistency_test")
ALARM_FIELDS = ("t_s", "alarm", "alarm_attack")


def _digest(verdicts: list[Verdict], fields: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    for v in verdicts:
        h.update(repr(tuple(_plain(getattr(v, f)) for f in fields)).encode())
    return h.hexdigest()[:16]


def _plain(x: Any) -> Any:
    if isinstance(x, tuple):
        return tuple(_plain(i) for i in x)
    if isinstance(x, (bool, str)) or x is None:
        return x
    if hasattr(x, "value"):  # an enum
        return int(x.value) if isinstance(x.value, int) else str(x.value)
    return float(x).hex()


def run_hashes(setup: EvalSetup, session_paths: list[Path]) -> Iterator[tuple[str, dict[str, str]]]:
    """(run key, {"judgement", "alarm", "verdicts"}) for every run of the protocol."""
    rows = Rows(setup)
    for index, path in enumerate(session_paths):
        prepared, bodies = _session(str(path), rows)
        clean = epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m)
        runs: list[tuple[str, list[Any]]] = [(f"{prepared.name}/{CLEAN}", clean)]
        track = attack_track(prepared)
        still = attacks.still_at(track, prepared.gps_t_s)
        for attack in setup.attack_kinds:
            kind_index = attacks.ATTACK_KINDS.index(attack)
            for repeat in range(setup.repeats):
                rng = np.random.default_rng([setup.seed, index, kind_index, repeat])
                scaled = rows.scaled_step_m()
                if attack == "small-bias-scaled" and scaled is None:
                    continue  # as evaluate: only below the paper's 1.41 m step
                spec = attacks.draw_attack(attack, track, rng, scaled, rows.epsilon_m(),
                                           setup.drift_mps)
                if spec is None:
                    continue
                oe, on = attacks.offsets(spec, prepared.gps_t_s, prepared.gps_east_m,
                                         prepared.gps_north_m, still)
                runs.append((f"{prepared.name}/{attack}/{repeat}",
                             epoch_fixes(prepared, prepared.gps_east_m + oe,
                                         prepared.gps_north_m + on)))
        for key, fixes in runs:
            for row, (predictor, factory) in rows.build().items():
                verdicts = [v for _, _, v in monitor_verdicts(factory(), prepared,
                                                              bodies[predictor], fixes)]
                yield f"{key}/{row}", {"judgement": _digest(verdicts, JUDGEMENT_FIELDS),
                                       "alarm": _digest(verdicts, ALARM_FIELDS),
                                       "verdicts": str(len(verdicts))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gpsguard_tools.verdict_hash",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("sessions", nargs="+")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--compare", type=Path, default=None)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    sessions = hdd.list_sessions(args.sessions)
    profile = ",".join(sorted({hdd.read_metadata(s).get("profile", "hdd-like")
                               for s in sessions}))
    setup = default_setup(None, None, args.repeats, args.seed, None, None,
                          bundled_profile(profile))
    hashes = dict(run_hashes(setup, sessions))
    n_verdicts = sum(int(h["verdicts"]) for h in hashes.values())
    args.out.write_text(json.dumps(hashes, indent=1, sort_keys=True) + "\n")
    print(f"{len(hashes)} runs, {n_verdicts} verdicts hashed -> {args.out}")
    if args.compare is None:
        return 0
    before = json.loads(args.compare.read_text())
    differ = [k for k in sorted(set(before) | set(hashes)) if before.get(k) != hashes.get(k)]
    for key in differ:
        b, a = before.get(key, {}), hashes.get(key, {})
        parts = [p for p in ("judgement", "alarm", "verdicts") if b.get(p) != a.get(p)]
        print(f"differs: {key} ({', '.join(parts)})")
    print(f"{len(differ)} of {len(hashes)} runs differ from {args.compare}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
