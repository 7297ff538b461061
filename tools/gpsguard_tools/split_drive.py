"""Cut one HDD session in two at a time: the first minutes to calibrate, the rest to evaluate.

``python -m gpsguard_tools.split_drive SESSION --at-min 4 --out DIR`` writes
``DIR/first/<name>-first`` and ``DIR/rest/<name>-rest`` (docs/calibrating.md).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from gpsguard_tools import hdd
from gpsguard_tools.drive import Drive


def split_drive(drive: Drive, at_s: float) -> tuple[Drive, Drive]:
    """``drive`` before and from ``at_s`` seconds after its first sample (every stream)."""
    start = min(drive.speed_t_s[0], drive.yaw_t_s[0], drive.gps_t_s[0])
    cut = start + at_s

    def part(before: bool, suffix: str) -> Drive:
        def keep(t: np.ndarray) -> np.ndarray:
            return t < cut if before else t >= cut

        s, y, g = keep(drive.speed_t_s), keep(drive.yaw_t_s), keep(drive.gps_t_s)
        return replace(drive, name=f"{drive.name}-{suffix}",
                       speed_t_s=drive.speed_t_s[s], speed_kmh=drive.speed_kmh[s],
                       yaw_t_s=drive.yaw_t_s[y], yaw_rate_dps_cw=drive.yaw_rate_dps_cw[y],
                       gps_t_s=drive.gps_t_s[g], lat_deg=drive.lat_deg[g],
                       lon_deg=drive.lon_deg[g])

    return part(True, "first"), part(False, "rest")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", type=Path)
    parser.add_argument("--at-min", type=float, required=True, help="where to cut (minutes)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    drive, _ = hdd.read_drive(args.session)
    first, rest = split_drive(drive, 60.0 * args.at_min)
    hdd.write_drive(first, args.out / "first" / first.name)
    hdd.write_drive(rest, args.out / "rest" / rest.name)
    print(f"{first.name}: {first.duration_s:.0f} s; {rest.name}: {rest.duration_s:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
