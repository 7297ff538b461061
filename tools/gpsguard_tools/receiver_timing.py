"""How many fixes are judged when a receiver's fixes are stamped off the 0.1 s grid.

    python -m gpsguard_tools.receiver_timing --profile consumer --seeds 2000-2019 \\
        --minutes 10 --rate-hz 1 --jitter-s 0.05 [--json-out FILE]

Each synthetic drive (``synth``) keeps the fixes of its receiver on a ``rate_hz`` grid and
stamps each up to ``jitter_s`` early or late (uniform), as a logger stamping receive times
does (the position stays that of the true time). The drive is then judged twice with the
bundled model and calibration of its profile, through the same core: the way ``gpsguard
evaluate`` does it (``prepare``, the gpsguard row), and the way the daemon does it
(``runtime.pipeline.LivePipeline`` fed the CAN samples and the fixes in time order). Per
drive and in total: fixes read, placed, judged by each, and the hours of driving.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from gpsguard.artifacts import bundled_artifacts, gpsguard_monitor, load_model
from gpsguard.nmea import GpsEpoch
from gpsguard.runtime.pipeline import LivePipeline
from gpsguard_tools.drive import Drive
from gpsguard_tools.prepare import (
    FixCounts,
    epoch_fixes,
    fix_counts,
    predict_bodies,
    prepare_drive,
    run_monitor,
)
from gpsguard_tools.synth import PROFILES, synthesize_drive

ON_GRID_S = 1e-3
STALE_S = 0.25
"""The daemon's default ``can.*.stale_after_s``."""


def resampled(drive: Drive, rate_hz: float, jitter_s: float,
              rng: np.random.Generator) -> Drive:
    """``drive`` with only its fixes on the ``rate_hz`` grid from its first fix, each
    stamped up to ``jitter_s`` off (uniform; the first one too). Order is kept."""
    t = drive.gps_t_s
    period = 1.0 / rate_hz
    phase = (t - t[0]) / period
    keep = np.abs(phase - np.round(phase)) * period <= ON_GRID_S
    stamps = t[keep] + rng.uniform(-jitter_s, jitter_s, int(keep.sum()))
    if np.any(np.diff(stamps) <= 0):
        raise ValueError(f"±{jitter_s} s of jitter reorders fixes {period} s apart")
    return replace(drive, gps_t_s=stamps, lat_deg=drive.lat_deg[keep],
                   lon_deg=drive.lon_deg[keep],
                   metadata={**drive.metadata, "receiver_timing": {
                       "rate_hz": rate_hz, "jitter_s": jitter_s}})


def offline_judged(drive: Drive, profile: str) -> FixCounts:
    """The fixes of ``drive`` as ``gpsguard evaluate``'s clean run counts them."""
    model_path, calibration_path = bundled_artifacts(profile)
    model = load_model(model_path)
    prepared = prepare_drive(drive)
    run = run_monitor(gpsguard_monitor(calibration_path, model), prepared,
                      predict_bodies(prepared, model),
                      epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m))
    return fix_counts(prepared, int(run.decided.sum()))


def live_judged(drive: Drive, profile: str) -> tuple[LivePipeline, list[float]]:
    """``drive`` fed to the daemon's pipeline: each fix once the CAN samples up to 0.1 s
    after it are in; the daemon clock is UTC less the first fix's time. Returns the
    pipeline and the time of each verdict (on that clock)."""
    model_path, calibration_path = bundled_artifacts(profile)
    model = load_model(model_path)
    pipeline = LivePipeline(gpsguard_monitor(calibration_path, model), model, STALE_S,
                            STALE_S)
    clock0 = float(drive.gps_t_s[0])
    speed_t, yaw_t = (drive.speed_t_s - clock0).tolist(), (drive.yaw_t_s - clock0).tolist()
    speed = (drive.speed_kmh / 3.6).tolist()
    yaw = (-np.radians(drive.yaw_rate_dps_cw)).tolist()
    i = j = 0
    verdict_t = []
    for utc, lat, lon in zip(drive.gps_t_s.tolist(), drive.lat_deg.tolist(),
                             drive.lon_deg.tolist(), strict=True):
        due = utc - clock0 + 0.1
        while i < len(speed_t) and speed_t[i] <= due:
            pipeline.on_speed(speed_t[i], speed[i])
            i += 1
        while j < len(yaw_t) and yaw_t[j] <= due:
            pipeline.on_yaw_rate(yaw_t[j], yaw[j])
            j += 1
        result = pipeline.on_gps(_epoch(utc, lat, lon, utc - clock0))
        if result is not None and result.verdict is not None:
            verdict_t.append(result.verdict.t_s)
    return pipeline, verdict_t


def _epoch(utc_s: float, lat: float, lon: float, receive_s: float) -> GpsEpoch:
    return GpsEpoch(utc_time_s=utc_s % 86400.0,
                    utc_date=datetime.fromtimestamp(utc_s, UTC).date(), valid=True,
                    lat_deg=lat, lon_deg=lon, speed_mps=None, course_deg=None, satellites=12,
                    hdop=0.8, fix_quality=1, sentence_types=("GGA", "RMC"),
                    receive_s=receive_s, raw_lines=())


def _seeds(text: str) -> list[int]:
    first, _, last = text.partition("-")
    return list(range(int(first), int(last or first) + 1))


def measure(profile: str, seeds: list[int], minutes: float, rate_hz: float,
            jitter_s: float) -> dict[str, Any]:
    """Per drive and in total: fixes read, placed, judged offline and live, hours."""
    drives = []
    for seed in seeds:
        drive = resampled(synthesize_drive(seed, minutes, profile), rate_hz, jitter_s,
                          np.random.default_rng([seed, 18]))
        offline = offline_judged(drive, profile)
        live, _ = live_judged(drive, profile)
        drives.append({**asdict(offline), "seed": seed, "live_judged": live.judged_fixes,
                       "hours": float(drive.gps_t_s[-1] - drive.gps_t_s[0]) / 3600.0})
        print(f"seed {seed}: {offline.summary()}, daemon judged {live.judged_fixes}")
    read = sum(d["read"] for d in drives)
    judged = sum(d["judged"] for d in drives)
    return {"profile": profile, "seeds": [seeds[0], seeds[-1]], "minutes": minutes,
            "rate_hz": rate_hz, "jitter_s": jitter_s, "drives": drives,
            "total": {"read": read, "placed": sum(d["placed"] for d in drives),
                      "judged": judged, "live_judged": sum(d["live_judged"] for d in drives),
                      "judged_fraction": judged / read if read else math.nan,
                      "hours": sum(d["hours"] for d in drives)}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gpsguard_tools.receiver_timing",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--profile", choices=PROFILES, default="consumer")
    parser.add_argument("--seeds", type=_seeds, default=_seeds("2000-2019"),
                        help="a seed or a range FIRST-LAST (default 2000-2019)")
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--rate-hz", type=float, default=1.0)
    parser.add_argument("--jitter-s", type=float, default=0.05)
    parser.add_argument("--json-out", type=Path, default=None)
    args = parser.parse_args(argv)
    result = measure(args.profile, args.seeds, args.minutes, args.rate_hz, args.jitter_s)
    t = result["total"]
    print(f"{len(result['drives'])} drives, {t['hours']:.2f} h: {t['judged']} of {t['read']} "
          f"fixes judged ({100 * t['judged_fraction']:.2f} %), by the daemon "
          f"{t['live_judged']}")
    if args.json_out is not None:
        args.json_out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
