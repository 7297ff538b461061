"""gpsguard gps-check: read an NMEA capture, a serial GPS or gpsd and report what the reader makes of it.

The field engineer's check at installation: does the receiver talk, at which rate, with a
fix, how much of what it sends is bad, and which profile ``detector.profile = "auto"`` would
pick for it (and why). It runs the daemon's own ``NmeaReader`` on the
daemon's own links (``SerialLink``, ``GpsdLink``), so it reads every source ``gps.port`` and
``gps.source`` can name: a serial device (or a pyserial URL such as ``socket://``),
``gpsd://HOST:PORT``, and, for a capture, a file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import stat
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO, Protocol

from gpsguard.commands.argtypes import fraction, positive_float, positive_int
from gpsguard.core.quantum import PositionQuantum
from gpsguard.errors import BadInputError, NoInputError, UnavailableError
from gpsguard.nmea import SECONDS_PER_DAY, GpsEpoch, NmeaReader
from gpsguard.quantization import (
    FORMAT_RESOLUTION_M,
    PositionSteps,
    fixes_quantum,
    quantum_text,
)
from gpsguard.receiver_profile import choose_profile

CHUNK_BYTES = 4096
FILE_CHUNK_STEP_S = 0.001
"""Synthetic receive-time step between two chunks of a file (s): far below the epoch timeout,
so a file's epochs complete by their content alone."""
GAP_FACTOR = 1.5
"""An interval between consecutive epochs longer than this many periods is a gap."""
MAX_GAPS_SHOWN = 20
"""Gaps the text report lists (the rest are counted); ``--json`` has them all."""
MISSING = "-"
"""How the epoch listing shows a field the receiver did not send."""
GPSD_SCHEME = "gpsd://"


class GpsLink(Protocol):
    """What gps-check reads: ``read()`` returns what arrived (``b""`` after a short timeout)."""

    def read(self) -> bytes: ...

    def close(self) -> None: ...


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="PATH|PORT|gpsd://HOST:PORT",
                        help="NMEA capture file, a serial port (character device such as "
                        "/dev/ttyACM0, or a pyserial URL), or gpsd (gpsd://127.0.0.1:2947): "
                        "what gps.port or gps.source names")
    parser.add_argument("--baud", type=positive_int, default=9600,
                        help="serial baud rate (default 9600)")
    parser.add_argument("--seconds", type=positive_float, default=10.0,
                        help="how long to read a serial port or gpsd (s, default 10)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--list", action="store_true", help="also print one line per epoch")
    parser.add_argument("--max-bad-rate", type=fraction, default=None, metavar="FRACTION",
                        help="exit 65 when more than this fraction of the sentences is bad "
                        "(checksum errors, truncated, unparsable …)")


def read_stream(stream: BinaryIO, reader: NmeaReader) -> list[GpsEpoch]:
    """Feed a file in CHUNK_BYTES chunks with synthetic receive times; all its epochs."""
    epochs: list[GpsEpoch] = []
    receive_s = 0.0
    while chunk := stream.read(CHUNK_BYTES):
        epochs += reader.feed(chunk, receive_s)
        receive_s += FILE_CHUNK_STEP_S
    return epochs + reader.flush(math.inf)


def read_link(link: GpsLink, reader: NmeaReader, seconds: float,
              clock: Callable[[], float] = time.monotonic) -> list[GpsEpoch]:
    """Read a live link for ``seconds`` (s, on ``clock``); all epochs it completed."""
    epochs: list[GpsEpoch] = []
    deadline = clock() + seconds
    while clock() < deadline:
        data = link.read()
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


def bad_rate(reader: NmeaReader) -> float | None:
    """Bad sentences over all sentences (good and bad); None when there were none."""
    bad = reader.stats.bad_sentences
    total = sum(reader.stats.sentences.values()) + bad
    return bad / total if total else None


def epoch_steps(epochs: list[GpsEpoch]) -> tuple[PositionSteps, PositionQuantum | None]:
    """The grid the valid fixes' positions sit on and what the error model carries of it,
    measured as the daemon does (``gpsguard.quantization.fixes_quantum``)."""
    fixes = [(e.utc_time_s, e.lat_deg, e.lon_deg) for e in epochs
             if e.valid and e.lat_deg is not None and e.lon_deg is not None]
    times: list[float] = []
    for utc_s, _, _ in fixes:  # receiver times, unwrapped over midnight
        times.append(utc_s if not times else
                     times[-1] + (utc_s - fixes[len(times) - 1][0]) % SECONDS_PER_DAY)
    return fixes_quantum([f[1] for f in fixes], [f[2] for f in fixes], times)


def _steps_dict(steps: PositionSteps, quantum: PositionQuantum | None) -> dict[str, Any] | None:
    if steps.text() is None:
        return None
    return dict(steps.as_dict(), error_model=None if quantum is None else {
        "north_m": quantum.north_m, "east_m": quantum.east_m,
        "sigma_north_m": quantum.sigma_m[0], "sigma_east_m": quantum.sigma_m[1],
        "fix_interval_s": quantum.fix_interval_s, "text": quantum_text(quantum)})


def summarize(reader: NmeaReader, epochs: list[GpsEpoch]) -> dict[str, Any]:
    """The JSON report: the documented keys first, then the details."""
    stats = reader.stats
    learnt = reader.learnt_types
    gaps = find_gaps(epochs, reader.rate_hz)
    rate = bad_rate(reader)
    steps, quantum = epoch_steps(epochs)
    return {
        "epochs": stats.epochs,
        "valid_fixes": stats.valid_fixes,
        "sentences": dict(sorted(stats.sentences.items())),
        "checksum_errors": stats.checksum_errors,
        "bad_sentences": stats.bad_sentences,
        "gaps": len(gaps),
        "rate_hz": reader.rate_hz,
        "fix_rate": round(stats.valid_fixes / stats.epochs, 4) if stats.epochs else None,
        "bad_rate": None if rate is None else round(rate, 6),
        "gap_list": [{"from": _clock_text(a), "to": _clock_text(b),
                      "seconds": round((b - a) % SECONDS_PER_DAY, 3)} for a, b in gaps],
        "bad_by_kind": {k: n for k, n in stats.bad_by_kind.items() if n},
        "overlong": stats.overlong,
        "garbage_bytes": stats.garbage_bytes,
        "late_sentences": stats.late_sentences,
        "untimed_epochs": stats.untimed_epochs,
        "epoch_sentence_types": sorted(learnt) if learnt is not None else None,
        "position_steps": _steps_dict(steps, quantum),
        "auto_profile": choose_profile(epochs).as_dict(),
    }


def _clock_text(utc_time_s: float) -> str:
    hours, rest = divmod(utc_time_s, 3600.0)
    minutes, seconds = divmod(rest, 60.0)
    return f"{int(hours):02d}:{int(minutes):02d}:{seconds:06.3f}"


def _field(value: object, unit: str = "", fmt: str = "") -> str:
    return MISSING if value is None else f"{value:{fmt}}{unit}"


def _epoch_line(epoch: GpsEpoch) -> str:
    where = (f"{epoch.lat_deg:.7f} {epoch.lon_deg:.7f}" if epoch.has_position else "no fix")
    return (f"{_clock_text(epoch.utc_time_s)}  {where}  {_field(epoch.speed_mps, ' m/s', '.2f')}"
            f"  {_field(epoch.course_deg, ' deg', '.1f')}  sats {_field(epoch.satellites)}"
            f" hdop {_field(epoch.hdop)} q {_field(epoch.fix_quality)}"
            f"  {','.join(epoch.sentence_types)}")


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
    steps = summary["position_steps"]
    if steps is not None:
        model = steps["error_model"]
        print(steps["text"] + (f"; {model['text']}" if model is not None else
                               "; not in the error model (finer than "
                               f"{FORMAT_RESOLUTION_M:g} m)"))
    auto = summary["auto_profile"]
    print(f"auto profile: {auto['profile']} ({auto['rule']}: {auto['reason']}; decided after "
          f"{auto['fixes']} valid fixes)")
    gaps = summary["gap_list"]
    print(f"gaps: {len(gaps)}" + ("" if rate is None else f" (intervals > {GAP_FACTOR / rate:.2f} s)"))
    for gap in gaps[:MAX_GAPS_SHOWN]:
        print(f"  {gap['from']} -> {gap['to']} ({gap['seconds']:.2f} s)")
    if len(gaps) > MAX_GAPS_SHOWN:
        print(f"  … and {len(gaps) - MAX_GAPS_SHOWN} more (--json lists them all)")
    counts = ", ".join(f"{k} {n}" for k, n in summary["sentences"].items())
    print(f"sentences: {counts or 'none'}")
    print(f"checksum errors: {summary['checksum_errors']}")
    kinds = ", ".join(f"{k} {n}" for k, n in summary["bad_by_kind"].items())
    bad = summary["bad_rate"]
    print(f"bad sentences: {summary['bad_sentences']}"
          + ("" if bad is None else f" ({100 * bad:.1f} % of all)") + (f" ({kinds})" if kinds else ""))
    for kind, line in reader.stats.examples.items():
        print(f"  first {kind}: {line}")
    print(f"garbage bytes: {summary['garbage_bytes']}, late sentences: {summary['late_sentences']}, "
          f"epochs without UTC time: {summary['untimed_epochs']}")


def _is_serial(source: str) -> bool:
    """A character device, or a pyserial URL (``socket://``, ``rfc2217://`` …) as gps.port takes."""
    if "://" in source:
        return True
    try:
        return stat.S_ISCHR(os.stat(source).st_mode)
    except OSError:
        return False


def open_link(source: str, baud: int) -> tuple[GpsLink, str]:
    """The daemon's link for a live ``source``, and how the report names it; UnavailableError
    with a hint when it cannot be opened."""
    from gpsguard.config import parse_gpsd_url
    from gpsguard.runtime.gps_source import GpsdLink, SerialLink

    if source.startswith(GPSD_SCHEME):
        try:
            address = parse_gpsd_url(source)
        except ValueError as exc:
            raise BadInputError(f"{source}: {exc}") from None
        try:
            return GpsdLink(address.host, address.port), "gpsd"
        except OSError as exc:
            raise UnavailableError(f"cannot connect to gpsd at {address}: {exc.strerror or exc} "
                                   "(is gpsd running and listening there? systemctl status gpsd)"
                                   ) from None
    try:
        return SerialLink(source, baud), f"serial port, {baud} baud"
    except (OSError, ValueError) as exc:  # serial.SerialException is an OSError
        raise UnavailableError(f"cannot open serial port {source}: {exc} (is the receiver "
                               "plugged in, and may this user open it? e.g. group dialout)") from None


def read_source(source: str, args: argparse.Namespace, reader: NmeaReader
                ) -> tuple[list[GpsEpoch], str]:
    """Every epoch of ``source`` and what kind of source it was."""
    if source.startswith(GPSD_SCHEME) or _is_serial(source):
        link, kind = open_link(source, args.baud)
        try:
            epochs = read_link(link, reader, args.seconds)
        except OSError as exc:
            raise UnavailableError(f"{source} ({kind}) failed while reading: {exc}") from None
        finally:
            link.close()
        return epochs, f"{kind}, {args.seconds:g} s"
    try:
        with Path(source).open("rb") as stream:
            return read_stream(stream, reader), "file"
    except OSError as exc:
        raise NoInputError(f"cannot read {source}: {exc.strerror or exc} (an NMEA capture file, "
                           "a serial port such as /dev/ttyACM0, or gpsd://HOST:PORT)") from None


def run(args: argparse.Namespace) -> int:
    source: str = args.source
    reader = NmeaReader()
    epochs, kind = read_source(source, args, reader)
    summary = summarize(reader, epochs)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_text(f"{source} ({kind})", summary, epochs, reader, args.list)
    if not reader.stats.sentences:
        raise BadInputError(f"no valid NMEA in {source}")
    rate = summary["bad_rate"]
    if args.max_bad_rate is not None and rate is not None and rate > args.max_bad_rate:
        raise BadInputError(f"{100 * rate:.2f} % of the sentences in {source} are bad, more than "
                            f"--max-bad-rate {args.max_bad_rate:g}")
    return 0
