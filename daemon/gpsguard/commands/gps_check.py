"""gpsguard gps-check: read an NMEA capture or a serial GPS and report what the reader makes of it.

The field engineer's check at installation: does the receiver talk, at which rate, with a
fix, and how much of what it sends is bad. It runs the daemon's own ``NmeaReader``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import stat
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO, Protocol

import serial

from gpsguard.nmea import SECONDS_PER_DAY, GpsEpoch, NmeaReader

CHUNK_BYTES = 4096
FILE_CHUNK_STEP_S = 0.001
"""Synthetic receive-time step between two chunks of a file (s): far below the epoch timeout,
so a file's epochs complete by their content alone."""
GAP_FACTOR = 1.5
"""An interval between consecutive epochs longer than this many periods is a gap."""
SERIAL_READ_TIMEOUT_S = 0.02
MAX_GAPS_SHOWN = 20
EX_NO_NMEA = 1
EX_UNREADABLE = 2


class SerialPort(Protocol):
    """The part of ``serial.Serial`` gps-check uses."""

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="PATH|PORT",
                        help="NMEA capture file, or a serial port (character device, e.g. /dev/ttyACM0)")
    parser.add_argument("--baud", type=int, default=9600, help="serial baud rate (default 9600)")
    parser.add_argument("--seconds", type=float, default=10.0,
                        help="how long to read a serial port (s, default 10)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--list", action="store_true", help="also print one line per epoch")


def read_stream(stream: BinaryIO, reader: NmeaReader) -> list[GpsEpoch]:
    """Feed a file in CHUNK_BYTES chunks with synthetic receive times; all its epochs."""
    epochs: list[GpsEpoch] = []
    receive_s = 0.0
    while chunk := stream.read(CHUNK_BYTES):
        epochs += reader.feed(chunk, receive_s)
        receive_s += FILE_CHUNK_STEP_S
    return epochs + reader.flush(math.inf)


def read_port(port: SerialPort, reader: NmeaReader, seconds: float,
              clock: Callable[[], float] = time.monotonic) -> list[GpsEpoch]:
    """Read a serial port for ``seconds`` (s, on ``clock``); all epochs it completed."""
    epochs: list[GpsEpoch] = []
    deadline = clock() + seconds
    while (now := clock()) < deadline:
        data = port.read(port.in_waiting or 1)
        now = clock()
        if data:
            epochs += reader.feed(data, now)
        epochs += reader.flush(now)
    return epochs + reader.flush(math.inf)


def find_gaps(epochs: list[GpsEpoch], rate_hz: float | None) -> list[tuple[float, float]]:
    """(from, to) UTC seconds of day of consecutive epochs further apart than GAP_FACTOR periods."""
    times = [e.utc_time_s for e in epochs]
    if rate_hz is None:
        return []
    limit_s = GAP_FACTOR / rate_hz + 1e-3  # UTC times have 10 ms steps: no float-noise gaps
    return [(a, b) for a, b in zip(times, times[1:], strict=False)
            if (b - a) % SECONDS_PER_DAY > limit_s]


def summarize(reader: NmeaReader, epochs: list[GpsEpoch]) -> dict[str, Any]:
    """The JSON report: the documented keys first, then the details."""
    stats = reader.stats
    learnt = reader.learnt_types
    return {
        "epochs": stats.epochs,
        "valid_fixes": stats.valid_fixes,
        "sentences": dict(sorted(stats.sentences.items())),
        "checksum_errors": stats.checksum_errors,
        "bad_sentences": stats.bad_sentences,
        "gaps": len(find_gaps(epochs, reader.rate_hz)),
        "rate_hz": reader.rate_hz,
        "fix_rate": round(stats.valid_fixes / stats.epochs, 4) if stats.epochs else None,
        "bad_by_kind": {k: n for k, n in stats.bad_by_kind.items() if n},
        "overlong": stats.overlong,
        "garbage_bytes": stats.garbage_bytes,
        "late_sentences": stats.late_sentences,
        "untimed_epochs": stats.untimed_epochs,
        "epoch_sentence_types": sorted(learnt) if learnt is not None else None,
    }


def _clock_text(utc_time_s: float) -> str:
    hours, rest = divmod(utc_time_s, 3600.0)
    minutes, seconds = divmod(rest, 60.0)
    return f"{int(hours):02d}:{int(minutes):02d}:{seconds:06.3f}"


def _epoch_line(epoch: GpsEpoch) -> str:
    where = (f"{epoch.lat_deg:.7f} {epoch.lon_deg:.7f}" if epoch.valid else "no fix")
    speed = "" if epoch.speed_mps is None else f" {epoch.speed_mps:.2f} m/s"
    course = "" if epoch.course_deg is None else f" {epoch.course_deg:.1f} deg"
    return (f"{_clock_text(epoch.utc_time_s)}  {where}{speed}{course}  sats {epoch.satellites}"
            f" hdop {epoch.hdop} q {epoch.fix_quality}  {','.join(epoch.sentence_types)}")


def _print_text(source: str, summary: dict[str, Any], epochs: list[GpsEpoch], reader: NmeaReader,
                listing: bool) -> None:
    if listing:
        for epoch in epochs:
            print(_epoch_line(epoch))
    fix_rate = summary["fix_rate"]
    rate = summary["rate_hz"]
    print(f"source: {source}")
    print(f"epochs: {summary['epochs']}, valid fixes: {summary['valid_fixes']}"
          + ("" if fix_rate is None else f" (fix rate {100 * fix_rate:.1f} %)"))
    learnt = summary["epoch_sentence_types"]
    print(f"rate: {'unknown' if rate is None else f'{rate:g} Hz'}, sentences per epoch: "
          f"{' '.join(learnt) if learnt else 'not learnt yet'}")
    gaps = find_gaps(epochs, reader.rate_hz)
    print(f"gaps: {len(gaps)}" + ("" if rate is None else f" (intervals > {GAP_FACTOR / rate:.2f} s)"))
    for start, stop in gaps[:MAX_GAPS_SHOWN]:
        print(f"  {_clock_text(start)} -> {_clock_text(stop)} ({(stop - start) % SECONDS_PER_DAY:.2f} s)")
    counts = ", ".join(f"{k} {n}" for k, n in summary["sentences"].items())
    print(f"sentences: {counts or 'none'}")
    print(f"checksum errors: {summary['checksum_errors']}")
    kinds = ", ".join(f"{k} {n}" for k, n in summary["bad_by_kind"].items())
    print(f"bad sentences: {summary['bad_sentences']}" + (f" ({kinds})" if kinds else ""))
    for kind, line in reader.stats.examples.items():
        print(f"  first {kind}: {line}")
    print(f"garbage bytes: {summary['garbage_bytes']}, late sentences: {summary['late_sentences']}, "
          f"epochs without UTC time: {summary['untimed_epochs']}")


def _is_char_device(path: str) -> bool:
    return stat.S_ISCHR(os.stat(path).st_mode)


def run(args: argparse.Namespace) -> int:
    source: str = args.source
    reader = NmeaReader()
    try:
        if _is_char_device(source):
            with serial.Serial(source, baudrate=args.baud, timeout=SERIAL_READ_TIMEOUT_S) as port:
                epochs = read_port(port, reader, args.seconds)
            kind = f"serial port, {args.baud} baud, {args.seconds:g} s"
        else:
            with Path(source).open("rb") as stream:
                epochs = read_stream(stream, reader)
            kind = "file"
    except serial.SerialException as exc:
        print(f"gps-check: cannot read serial port {source}: {exc}", file=sys.stderr)
        return EX_UNREADABLE
    except OSError as exc:
        print(f"gps-check: cannot read {source}: {exc.strerror or exc}", file=sys.stderr)
        return EX_UNREADABLE
    summary = summarize(reader, epochs)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_text(f"{source} ({kind})", summary, epochs, reader, args.list)
    if not reader.stats.sentences:
        print(f"gps-check: no valid NMEA in {source}", file=sys.stderr)
        return EX_NO_NMEA
    return 0
