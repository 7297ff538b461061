"""How often ``detector.profile = "auto"`` picks the right profile on synthetic drives.

``python -m gpsguard_tools.auto_profile_bench --seeds 9200 9239`` writes the first
``--seconds`` of each seed's drive of each profile as NMEA (RMC alone, at the rates a
receiver of the profile would send; the phone's as its receiver writes them, GGA + RMC, also
jittered by ± 50 ms and on a 1e-4° grid) and prints, per case, how many drives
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
from gpsguard_tools.replay import nmea_epoch, receiver_output
from gpsguard_tools.synth import as_logged, synthesize_drive

CASES = (("hdd-like", 20.0), ("hdd-like", 10.0), ("hdd-like", 5.0), ("consumer", 10.0),
         ("consumer", 5.0))
"""(profile, NMEA rate Hz): the hdd-like logger's 100 Hz fixes decimated as the bench does."""
PHONE_LOGGED = {"jitter_max_s": 0.05, "quantum_deg": 1e-4}
"""How the phone's jittered, quantized case is logged (``synth.as_logged``)."""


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


def receiver_nmea(drive: Drive, seconds: float = 40.0) -> bytes:
    """The drive's fixes of its first ``seconds`` at their recorded times, as its receiver
    writes them (``replay.receiver_output``: GGA with its quality and HDOP, GST if it sends one,
    RMC)."""
    receiver = receiver_output(drive)
    keep = drive.gps_t_s - drive.gps_t_s[0] <= seconds
    return b"".join(nmea_epoch(float(t), float(lat), float(lon), 10.0, 0.0, receiver=receiver)
                    for t, lat, lon in zip(drive.gps_t_s[keep], drive.lat_deg[keep],
                                           drive.lon_deg[keep], strict=True))


def epochs_of(data: bytes) -> list[GpsEpoch]:
    """Every epoch the daemon's reader makes of ``data``."""
    reader = NmeaReader()
    return reader.feed(data, 0.0) + reader.flush(float("inf"))


def _decimated(profile: str, rate_hz: float, seconds: float) -> Callable[[int], bytes]:
    def nmea(seed: int) -> bytes:
        drive = synthesize_drive(seed, seconds / 60.0 + 0.1, profile)
        return drive_nmea(drive, rate_hz, seconds=seconds)
    return nmea


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs=2, metavar=("FIRST", "LAST"), required=True)
    parser.add_argument("--seconds", type=float, default=40.0)
    args = parser.parse_args()
    seeds = range(args.seeds[0], args.seeds[1] + 1)
    minutes = args.seconds / 60.0 + 0.1
    cases: list[tuple[str, str, Callable[[int], bytes]]] = [
        (profile, f"{profile} at {rate_hz:g} Hz", _decimated(profile, rate_hz, args.seconds))
        for profile, rate_hz in CASES]
    cases.append(("phone", "phone at 1 Hz, as its receiver writes it",
                  lambda seed: receiver_nmea(synthesize_drive(seed, minutes, "phone"),
                                             args.seconds)))
    cases.append(("phone", "phone at 1 Hz, jittered ± 50 ms, on a 1e-4° grid",
                  lambda seed: receiver_nmea(as_logged(synthesize_drive(seed, minutes, "phone"),
                                                       **PHONE_LOGGED), args.seconds)))
    for profile, name, nmea in cases:
        rules: Counter[str] = Counter()
        right, fixes = 0, []
        for seed in seeds:
            choice = choose_profile(epochs_of(nmea(seed)))
            right += choice.profile == profile
            rules[f"{choice.profile}/{choice.rule}"] += 1
            fixes.append(choice.fixes)
        print(f"{name}: {right}/{len(seeds)} right; "
              f"{dict(sorted(rules.items()))}; decided after {min(fixes)}-{max(fixes)} fixes")


if __name__ == "__main__":
    main()
