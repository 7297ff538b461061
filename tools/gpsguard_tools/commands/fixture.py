"""gpsguard fixture: derive the real-capture test fixture (tests/data/comma2k19-rav4) from comma2k19."""

from __future__ import annotations

import argparse
from pathlib import Path

from gpsguard_tools.comma2k19 import MESSAGES, convert


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source_dir", type=Path,
                        help="the comma2k19 segment's arrays (CAN_raw_can_t.npy, ..., LICENSE)")
    parser.add_argument("dbc", type=Path,
                        help="opendbc's toyota_2017.dbc (LICENSE-opendbc beside it)")
    parser.add_argument("out_dir", type=Path, help="folder to write the fixture into")


def run(args: argparse.Namespace) -> int:
    summary = convert(args.source_dir, args.dbc, args.out_dir)
    for frame_id, count in summary.frames_by_id.items():
        print(f"0x{frame_id:03X} {MESSAGES[frame_id][0]}: {count} frames")
    print(f"{summary.fixes} fixes; UTC - monotonic clock = {summary.utc_offset_us / 1e6:.6f} s; "
          f"frames {summary.first_frame_utc_s:.6f} … {summary.last_frame_utc_s:.6f}")
    for name, size in summary.file_bytes.items():
        print(f"{summary.out_dir / name}  {size} bytes")
    return 0
