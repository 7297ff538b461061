"""The figure of docs/detector.md: a slow drift the per-epoch checks miss, caught and latched.

    python -m gpsguard_tools.consistency_plot --out docs/img/consistency-slow-drift.png

One synthetic hdd-like drive (seed 0, 20 min) with a 0.5 m/s slow-drift (drawn with seed 3),
the bundled model and calibration; top: the per-epoch displacement error against μ0 + ε0
and the static threshold; middle: each horizon's z / threshold, and its along-track z
against the odometer / threshold; bottom: the alarms of the per-epoch configuration and of
the latched one, against the offset label.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from gpsguard.artifacts import bundled_path, gpsguard_monitor, load_model
from gpsguard_tools import attacks
from gpsguard_tools.evaluate import attack_track
from gpsguard_tools.plots import _pyplot
from gpsguard_tools.prepare import epoch_fixes, monitor_verdicts, predict_bodies, prepare_drive
from gpsguard_tools.synth import synthesize_drive

DRIFT_MPS = 0.5
WINDOW_S = (-60.0, 240.0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = parser.parse_args(argv)
    drive = prepare_drive(synthesize_drive(0, 20.0))
    model = load_model(bundled_path("model.npz"))
    spec = attacks.draw_attack("slow-drift", attack_track(drive), np.random.default_rng(3),
                               drift_mps=DRIFT_MPS)
    assert spec is not None
    oe, on = attacks.offsets(spec, drive.gps_t_s, drive.gps_east_m, drive.gps_north_m)
    fixes = epoch_fixes(drive, drive.gps_east_m + oe, drive.gps_north_m + on)
    bodies = predict_bodies(drive, model)
    calibration = bundled_path("calibration.json")
    rows = {}
    for name, mode in (("per-epoch (gpsguard-epoch)", "gpsguard-epoch"),
                       ("latched (gpsguard)", "gpsguard")):
        monitor = gpsguard_monitor(calibration, model, mode)
        out = []
        for _, _, v in monitor_verdicts(monitor, drive, bodies, fixes):
            per_horizon = {}
            if monitor.last_consistency is not None:
                per_horizon = {h.horizon_s: (h.z / h.z_threshold, h.along_z / h.along_threshold)
                               for h in monitor.last_consistency.horizons}
            out.append((v.t_s - spec.onset_s, v.displacement_error_m, v.alarm, per_horizon))
        rows[name] = out
    cal = gpsguard_monitor(calibration, model, "gpsguard-epoch").detector.calibration
    _plot(rows, cal.mu0_m + cal.epsilon_sigmas * cal.sigma0_m, cal.displacement_threshold_m,
          spec, args.out)
    print(f"wrote {args.out}")
    return 0


Row = tuple[float, float, bool, dict[float, tuple[float, float]]]
"""Time from the onset, per-epoch error, alarm, horizon → (z, along-track z) / threshold."""


def _plot(rows: dict[str, list[Row]], epsilon_m: float,
          threshold_m: float, spec: attacks.AttackSpec, out: Path) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    latched = rows["latched (gpsguard)"]
    t = np.array([r[0] for r in latched])
    keep = (t >= WINDOW_S[0]) & (t <= WINDOW_S[1])
    axes[0].plot(t[keep], np.array([r[1] for r in latched])[keep], lw=0.6, label="|d_gps − d_pred|")
    axes[0].axhline(epsilon_m, color="tab:orange", ls="--", label="μ0 + ε0")
    axes[0].axhline(threshold_m, color="tab:red", ls="--", label="static threshold")
    axes[0].set_ylabel("per-epoch error (m)")
    axes[0].legend(loc="upper right", fontsize=8)
    nan = (np.nan, np.nan)
    for horizon, colour in ((10.0, "tab:blue"), (60.0, "tab:green")):
        z = np.array([r[3].get(horizon, nan) for r in latched])
        axes[1].plot(t[keep], z[keep, 0], lw=0.8, color=colour, label=f"{horizon:g} s horizon")
        axes[1].plot(t[keep], z[keep, 1], lw=0.8, color=colour, ls=":",
                     label=f"{horizon:g} s, along-track against the odometer")
    axes[1].axhline(1.0, color="tab:red", ls="--", label="threshold")
    axes[1].set_ylabel("z / threshold")
    axes[1].set_ylim(0, 5)
    axes[1].legend(loc="upper right", fontsize=8)
    for i, (name, r) in enumerate(rows.items()):
        tt = np.array([x[0] for x in r])
        k = (tt >= WINDOW_S[0]) & (tt <= WINDOW_S[1])
        axes[2].fill_between(tt[k], i, i + 0.8 * np.array([x[2] for x in r])[k], step="post",
                             label=f"alarm, {name}")
    end = spec.hold_s
    axes[2].axvspan(0.0, WINDOW_S[1], color="0.85", zorder=0, label="position spoofed")
    axes[2].axvline(end, color="k", lw=0.8, ls=":")
    axes[2].set_yticks([])
    axes[2].legend(loc="upper left", fontsize=8)
    axes[2].set_xlabel(f"time from the onset of a {spec.drift_mps:g} m/s slow drift (s); "
                       f"the drift stops at {end:.0f} s, the offset is held")
    fig.suptitle("A slow drift: under ε in every epoch, caught by the horizons and the "
                 "odometer, and latched")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
