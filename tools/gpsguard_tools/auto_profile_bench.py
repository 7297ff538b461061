"""How often ``detector.profile = "auto"`` picks the right profile on synthetic drives.

``python -m gpsguard_tools.auto_profile_bench --seeds 9200 9239`` writes the first
``--seconds`` of each seed's drive of each profile as NMEA (GGA + RMC, at the rates a
receiver of the profile would send) and prints, per profile and rate, how many drives
``receiver_profile.choose_profile`` got right, by which rule, and after how many fixes.
"""

from __future__ import annotations

import argparse
from collections import Counter
from collections.abc import Callable
from datetime import UTC, datetime

import numpy as np

from gpsguard.nmea import GpsEpoch, NmeaReader
from gpsguard.receiver_profile import choose_profile
from gpsguard_tools.drive import Drive
from gpsguard_tools.nmea_writer import format_gga, format_rmc
from gpsguard_tools.synth import synthesize_drive

CASES = (("hdd-like", 20.0), ("hdd-like", 10.0), ("hdd-like", 5.0), ("consumer", 10.0),
         ("consumer", 5.0))
"""(profile, NMEA rate Hz): the hdd-like logger's 100 Hz fixes decimated as the bench does."""


def drive_nmea(drive: Drive, rate_hz: float, quality: int | None = None,
               minute_decimals: int = 6, extra: Callable[[datetime], str] | None = None,
               seconds: float = 40.0) -> bytes:
    """The drive's first ``seconds`` of fixes at ``rate_hz`` as GGA (fix ``quality``) + RMC,
    then ``extra(utc)`` (a GST) per epoch; ``quality`` None: RMC alone (a receiver that says
    nothing of its fix's quality)."""
    t = drive.gps_t_s
    phase = (t - t[0]) * rate_hz
    keep = np.flatnonzero((np.abs(phase - np.round(phase)) < 1e-3) & (t - t[0] <= seconds))
    lines = []
    for i in keep:
        utc = datetime.fromtimestamp(float(t[i]), tz=UTC)
        lat, lon = float(drive.lat_deg[i]), float(drive.lon_deg[i])
        gga = "" if quality is None else format_gga(utc, lat, lon, quality=quality,
                                                      minute_decimals=minute_decimals)
        lines.append(gga + format_rmc(utc, lat, lon, 10.0, 0.0, minute_decimals=minute_decimals)
                     + (extra(utc) if extra is not None else ""))
    return "".join(lines).encode()


def epochs_of(data: bytes) -> list[GpsEpoch]:
    """Every epoch the daemon's reader makes of ``data``."""
    reader = NmeaReader()
    return reader.feed(data, 0.0) + reader.flush(float("inf"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs=2, metavar=("FIRST", "LAST"), required=True)
    parser.add_argument("--seconds", type=float, default=40.0)
    args = parser.parse_args()
    seeds = range(args.seeds[0], args.seeds[1] + 1)
    for profile, rate_hz in CASES:
        rules: Counter[str] = Counter()
        right, fixes = 0, []
        for seed in seeds:
            drive = synthesize_drive(seed, args.seconds / 60.0 + 0.1, profile)
            choice = choose_profile(epochs_of(drive_nmea(drive, rate_hz, seconds=args.seconds)))
            right += choice.profile == profile
            rules[f"{choice.profile}/{choice.rule}"] += 1
            fixes.append(choice.fixes)
        print(f"{profile} at {rate_hz:g} Hz: {right}/{len(seeds)} right; "
              f"{dict(sorted(rules.items()))}; decided after {min(fixes)}-{max(fixes)} fixes")


if __name__ == "__main__":
    main()
