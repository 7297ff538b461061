"""The grid a drive's GPS positions sit on (``gpsguard.quantization``), for the offline tools.

    python -m gpsguard_tools.position_steps SESSIONS...

``drive_position_steps`` is what the HDD reader, ``evaluate`` or ``calibrate`` call on a
``Drive``; the command prints each session's, as ``gpsguard gps-check`` does for a receiver.
"""

from __future__ import annotations

import argparse
import sys

from gpsguard.errors import CommandError
from gpsguard.quantization import MIN_DISTINCT, PositionSteps, position_steps
from gpsguard_tools import hdd
from gpsguard_tools.drive import Drive


def drive_position_steps(drive: Drive) -> PositionSteps:
    """The grid of ``drive``'s fixes, with its steps in metres at their latitude."""
    return position_steps(drive.lat_deg, drive.lon_deg)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gpsguard_tools.position_steps",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("sessions", nargs="+", help="HDD sessions (or folders of them)")
    args = parser.parse_args(argv)
    try:
        for path in hdd.list_sessions(args.sessions):
            drive, _ = hdd.read_drive(path)
            print(f"{drive.name}: {_describe(drive_position_steps(drive))}")
    except CommandError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return exc.exit_code
    return 0


def _describe(steps: PositionSteps) -> str:
    lat, lon = steps.distinct
    text = steps.text()
    if text is None:
        text = (f"too few distinct positions to tell a grid (fewer than {MIN_DISTINCT})"
                if max(lat, lon) < MIN_DISTINCT
                else "positions not quantized (on no grid of 1 cm or coarser)")
    return f"{text} [{lat} distinct latitudes, {lon} longitudes]"


if __name__ == "__main__":
    sys.exit(main())
