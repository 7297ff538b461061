"""Measure the replayer's pacing drift: replay a long synthetic drive at real time.

    python -m gpsguard_tools.replay_drift --minutes 60 --json-out out.json

Frames go to a python-can virtual bus, NMEA to /dev/null. Lateness = actual send time −
deadline, sampled once per second of drive time; drift = median lateness over the last
minute − median over the first minute.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import can
import numpy as np

from gpsguard.frames import FrameCodec
from gpsguard.runtime.clock import ScaledClock
from gpsguard_tools.replay import Replayer, drive_events, gps_track
from gpsguard_tools.synth import synthesize_drive


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--speed", type=float, default=1.0)
    parser.add_argument("--json-out", default=None)
    args = parser.parse_args()
    drive = synthesize_drive(5150, args.minutes)
    track = gps_track(drive, 10.0)
    codec = FrameCodec()
    start = float(min(drive.speed_t_s[0], drive.yaw_t_s[0], track.t_s[0]))
    bus = can.Bus(interface="virtual", channel=f"drift-{os.getpid()}", preserve_timestamps=True)
    sink = os.open(os.devnull, os.O_WRONLY)
    clock = ScaledClock(start, args.speed)
    wall0 = time.monotonic()
    stats = Replayer(bus, lambda data: os.write(sink, data), clock).run(
        drive_events(drive, track, codec), start, start)
    wall = time.monotonic() - wall0
    bus.shutdown()
    t = np.array([x for x, _ in stats.lateness])
    late = np.array([y for _, y in stats.lateness]) * 1e3
    first, last = late[t < 60.0], late[t > t[-1] - 60.0]
    result = {
        "minutes": args.minutes, "speed": args.speed, "frames": stats.frames,
        "epochs": stats.epochs, "wall_s": wall, "expected_wall_s": float(t[-1]) / args.speed,
        "lateness_ms": {"median": float(np.median(late)), "p99": float(np.percentile(late, 99)),
                        "max_sampled": float(late.max())},
        "max_lateness_ms": stats.late_s * 1e3,
        "drift_ms": float(np.median(last) - np.median(first)),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
    }
    print(json.dumps(result, indent=2))
    if args.json_out:
        with open(args.json_out, "w") as fh:
            json.dump(result, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
