"""gpsguard replay: an HDD session (or a recorded CAN log + NMEA) onto a CAN bus and a GPS port."""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import sys
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType

import can

from gpsguard.commands.argtypes import non_negative_float, non_negative_int, positive_float
from gpsguard.errors import BadInputError, NoInputError, UnavailableError, no_input
from gpsguard.frames import FrameCodec
from gpsguard.runtime.can_link import OPEN_ERRORS, open_error
from gpsguard.runtime.clock import ScaledClock
from gpsguard_tools import hdd
from gpsguard_tools.replay import GAP_MIN_S, MAX_LATE_S, Event, Replayer, ReplayStats
from gpsguard_tools.replay_cli import (
    ReplayArgumentError,
    attacked_track,
    is_log,
    labels_document,
    log_events,
    parse_attack,
    plan_attacks,
    session_events,
    write_labels,
)
from gpsguard_tools.replay_track import TrackCounts


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", type=Path, help="HDD session folder, or a CAN log "
                        "(.log/.asc/.blf, with --nmea)")
    parser.add_argument("--can-interface", default="socketcan", help="python-can interface")
    parser.add_argument("--can-channel", default="vcan0", help="CAN channel (default vcan0)")
    gps = parser.add_mutually_exclusive_group(required=True)
    gps.add_argument("--gps-port", help="serial device to write NMEA to")
    gps.add_argument("--gps-pty", action="store_true", help="create a pty and print its path")
    gps.add_argument("--gps-fd", type=non_negative_int, help="write NMEA to this inherited file descriptor "
                     "(a pty master a test harness opened)")
    parser.add_argument("--nmea", type=Path, default=None, help="NMEA file to replay with a log")
    parser.add_argument("--gps-rate", type=positive_float, default=None, metavar="HZ",
                        help="resample a session's fixes onto this many NMEA epochs per second, "
                             "interpolating between fixes (default: every recorded fix at its "
                             "recorded time)")
    parser.add_argument("--speed", type=positive_float, default=1.0, help="times real time (default 1)")
    parser.add_argument("--attack", action="append", default=[], metavar="TYPE[:k=v,...]",
                        help="inject an attack (onset=S, duration=S, magnitude=X); repeatable")
    parser.add_argument("--drift-mps", type=positive_float, default=None,
                        help="slow-drift's rate in m/s (default: drawn from 0.1-1)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed for drawn attack parameters")
    parser.add_argument("--labels-out", type=Path, default=None, help="ground-truth epochs (JSON)")
    parser.add_argument("--loop", action="store_true", help="replay again and again")
    parser.add_argument("--delay", type=non_negative_float, default=0.0,
                        help="wait this many seconds before the first frame (let the unit under "
                             "test start)")
    parser.add_argument("--max-late-ms", type=non_negative_float, default=MAX_LATE_S * 1e3,
                        help="skip a CAN frame that could not be sent within this many ms of its "
                             "time (the bus stamps it on arrival, so a late one would move the "
                             "vehicle's signals against the GPS); 0: send every frame, however "
                             f"late (default {MAX_LATE_S * 1e3:g})")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def run(args: argparse.Namespace) -> int:
    try:
        source = _source(args)
    except ReplayArgumentError as exc:
        print(f"gpsguard replay: {exc}", file=sys.stderr)
        return 2
    except hdd.HddFormatError as exc:
        raise BadInputError(str(exc)) from None
    except OSError as exc:
        raise no_input(exc.filename or args.session, exc) from None
    events_factory, total_s, first_s, gps = source
    max_late_s = args.max_late_ms / 1e3 if args.max_late_ms > 0 else None
    try:
        bus = can.Bus(interface=args.can_interface, channel=args.can_channel, ignore_config=True)
    except OPEN_ERRORS as exc:
        raise open_error(exc, args.can_interface, args.can_channel) from None
    try:
        fd, write = _gps_writer(args)
    except OSError as exc:
        bus.shutdown()
        raise UnavailableError(f"cannot open GPS port {args.gps_port}: {exc.strerror or exc} "
                               "(a serial device or a pty's path; --gps-pty makes one)") from None
    stopping = False

    def stop(_signum: int, _frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True
        replayer.stop()

    replayer: Replayer
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    if gps is not None:
        _say_gps(gps, args.quiet)
    try:
        if args.delay > 0:
            time.sleep(args.delay)
        while True:
            clock = ScaledClock(first_s, args.speed)
            replayer = Replayer(bus, write, clock, None if args.quiet else _progress(total_s),
                                max_late_s)
            stats = replayer.run(events_factory(), first_s, first_s)
            if not args.quiet:
                print(f"\r{stats.frames} frames, {stats.epochs} GPS epochs sent; "
                      f"largest lateness {stats.late_s * 1e3:.2f} ms"
                      + (f"; {stats.send_errors} frames failed to send" if stats.send_errors else ""),
                      file=sys.stderr)
            if stats.skipped_frames:  # said even with --quiet: the replay was not all there
                print(f"gpsguard replay: {stats.skipped_frames} frames skipped, more than "
                      f"{args.max_late_ms:g} ms late (this machine could not keep up); "
                      f"{len(stats.gaps)} gaps of {GAP_MIN_S:g} s or more", file=sys.stderr)
            if stopping or not args.loop:
                break
    finally:
        bus.shutdown()
        os.close(fd)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


Source = tuple[Callable[[], Iterator[Event]], float, float, TrackCounts | None]
"""(the events, afresh; drive seconds; first event's time; what became of the fixes)."""


def _source(args: argparse.Namespace) -> Source:
    for path in (args.session, args.nmea):
        if path is not None and not path.exists():
            raise NoInputError(f"cannot read {path}: no such file or folder")
    if is_log(args.session):
        if args.gps_rate is not None:
            raise ReplayArgumentError("--gps-rate resamples an HDD session's fixes; a recorded "
                                      "log's NMEA is replayed as recorded")
        events, _, counts = log_events(args.session, args.nmea,
                                       [parse_attack(a) for a in args.attack], args.seed,
                                       args.drift_mps)
        first, last = events[0].t_s, events[-1].t_s
        return (lambda: iter(events)), last - first, first, counts
    drive, report = hdd.read_drive(args.session)
    specs = plan_attacks(drive, [parse_attack(a) for a in args.attack], args.seed,
                         args.drift_mps)
    track = attacked_track(drive, specs, args.gps_rate)
    if track.t_s.size == 0 and args.gps_rate is not None:
        raise ReplayArgumentError(f"--gps-rate {args.gps_rate:g}: no epoch of that grid "
                                  "lies at or between the session's fixes")
    if args.labels_out:
        write_labels(args.labels_out, labels_document(drive, specs, track, args.gps_rate))
    codec = FrameCodec()
    first = float(min(drive.speed_t_s[0], drive.yaw_t_s[0], track.t_s[0]))
    last = float(max(drive.speed_t_s[-1], drive.yaw_t_s[-1], track.t_s[-1]))
    return (lambda: session_events(drive, track, codec)), last - first, first, \
        _with_read_duplicates(track.counts, report)


def _with_read_duplicates(counts: TrackCounts | None, report: hdd.ReadReport) -> TrackCounts | None:
    """The counts with the fix rows the HDD reader dropped as exact repeats; CAN ones said."""
    for name in ("vel.csv", "yaw.csv"):
        if report.duplicates_dropped.get(name):
            print(f"gpsguard replay: {name}: {report.duplicates_dropped[name]} exact duplicate "
                  "rows, not sent twice", file=sys.stderr)
    repeated = report.duplicates_dropped.get("rtk_pos.csv", 0)
    if counts is None or not repeated:
        return counts
    return dataclasses.replace(counts, recorded=counts.recorded + repeated,
                               duplicates=counts.duplicates + repeated)


def _say_gps(counts: TrackCounts, quiet: bool) -> None:
    """The fix counts before the replay; with --quiet only when the fixes were not in order."""
    if not quiet or counts.duplicates or counts.out_of_order:
        print(f"gpsguard replay: {counts.summary()}", file=sys.stderr)
    hint = counts.hint()
    if hint is not None and not quiet:
        print(f"gpsguard replay: {hint}", file=sys.stderr)


def _gps_writer(args: argparse.Namespace) -> tuple[int, Callable[[bytes], object]]:
    if args.gps_pty:
        master, slave = os.openpty()
        tty.setraw(slave)
        # nobody may be reading yet: a full pty drops epochs instead of stalling the replay
        os.set_blocking(master, False)
        print(os.ttyname(slave), flush=True)
        return master, _nonblocking_writer(master)
    if args.gps_fd is not None:
        return args.gps_fd, lambda data: os.write(args.gps_fd, data)
    fd = os.open(args.gps_port, os.O_WRONLY | os.O_NOCTTY)
    return fd, lambda data: os.write(fd, data)


def _nonblocking_writer(fd: int) -> Callable[[bytes], object]:
    dropped = [0]

    def write(data: bytes) -> None:
        try:
            os.write(fd, data)
        except BlockingIOError:
            dropped[0] += 1
            if dropped[0] == 1:
                print("gpsguard replay: nobody reads the GPS pty; dropping epochs", file=sys.stderr)
    return write


def _progress(total_s: float) -> Callable[[ReplayStats, float], None]:
    last = [0.0]

    def show(stats: ReplayStats, t_rel_s: float) -> None:
        now = time.monotonic()
        if now - last[0] >= 0.5:
            last[0] = now
            print(f"\r{t_rel_s:8.1f} / {total_s:.1f} s, {stats.frames} frames", end="",
                  file=sys.stderr, flush=True)
    return show
