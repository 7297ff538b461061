"""How often the daemon's receiver-noise watch (``gpsguard.receiver_watch``) speaks, per
receiver and profile, on synthetic drives.

``python -m gpsguard_tools.noise_watch_bench --seed 58 --sessions 20 --minutes 10`` makes
``--sessions`` drives of each receiver profile (session seeds seed × 1000 …) and feeds each
drive's judged fixes, as the daemon judges them (one per 0.1 s epoch, standstill from the
CAN speed), to a watch expecting each bundled profile's noise. It prints, per (receiver,
profile): the drives with enough standstill to judge, the drives warned, and the time the flag
was up. A receiver under its own profile should never be warned; a metre-level one under the
cm-level profile should.
"""

from __future__ import annotations

import argparse

from gpsguard.artifacts import BUNDLED_PROFILES, bundled_artifacts, load_calibration_document
from gpsguard.receiver_watch import MIN_PAIRS, NoiseWatch, expected_sigma_m
from gpsguard_tools.prepare import PreparedDrive, epoch_fixes, prepare_drive
from gpsguard_tools.synth import synthesize_drive


def profile_noise_m(profile: str) -> float:
    """The bundled profile's expected standstill σ (``receiver_watch.expected_sigma_m``)."""
    document = load_calibration_document(bundled_artifacts(profile)[1])
    return expected_sigma_m(float(document["predictors"]["mlp"].get("reference_noise_m", 0.0)))


def watch_drive(d: PreparedDrive, expected_m: float) -> tuple[int, bool, float]:
    """(standstill pairs seen, warned, seconds with the flag up) of one drive."""
    watch = NoiseWatch(expected_m)
    fixes = epoch_fixes(d, d.gps_east_m, d.gps_north_m)
    last = None
    still = True
    pairs = 0
    up_s = 0.0
    warned = False
    for k, fix in enumerate(fixes):
        motion = d.motions[k]
        still = still and motion is not None and motion.stationary
        if fix is None:
            continue
        if last is not None:
            if watch.noisy:
                up_s += fix.t_s - last.t_s
            disp = (fix.east_m - last.east_m, fix.north_m - last.north_m)
            pairs += still and 0.0 < fix.t_s - last.t_s <= 1.5
            report = watch.observe(fix.t_s, disp, still)
            warned = warned or (report is not None and report.noisy)
        else:
            watch.observe(fix.t_s, (0.0, 0.0), False)
        last, still = fix, True
    return pairs, warned, up_s


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--minutes", type=float, default=10.0)
    args = parser.parse_args(argv)
    expected = {p: profile_noise_m(p) for p in BUNDLED_PROFILES}
    print("profile  expected σ per axis between standstill fixes (m): "
          + ", ".join(f"{p} {m:.3f}" for p, m in expected.items()))
    print(f"| receiver | profile | drives judged (≥ {MIN_PAIRS} standstill pairs) | warned "
          "| flag up | standstill pairs | driving |")
    print("|---|---|---|---|---|---|---|")
    for receiver in BUNDLED_PROFILES:
        drives = [prepare_drive(synthesize_drive(args.seed * 1000 + i, args.minutes, receiver))
                  for i in range(args.sessions)]
        hours = sum(float(d.epoch_t_s[-1] - d.epoch_t_s[0]) for d in drives) / 3600.0
        for profile, m in expected.items():
            results = [watch_drive(d, m) for d in drives]
            judged = sum(p >= MIN_PAIRS for p, _, _ in results)
            warned = sum(w for _, w, _ in results)
            up_h = sum(u for _, _, u in results) / 3600.0
            pairs = sum(p for p, _, _ in results)
            print(f"| {receiver} | {profile} | {judged} of {len(drives)} | {warned} "
                  f"| {100 * up_h / hours:.1f} % | {pairs:,} | {hours:.2f} h |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
