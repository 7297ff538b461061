"""The GPS source layer: backoff, one log line per outage, link changes, and the reader's reset.

The sources here are scripted (no device) or a loopback TCP server speaking gpsd's protocol;
tests/test_gps_faults.py unplugs a real pty under a running daemon and tests/test_gpsd.py runs
against a real gpsd.
"""

from __future__ import annotations

import logging
import socket
import threading
from collections.abc import Iterator
from datetime import UTC, datetime

import pytest

from gpsguard.frames import DaemonState
from gpsguard.nmea import NmeaReader
from gpsguard.runtime.clock import ScaledClock, SystemClock
from gpsguard.runtime.events import StateTracker
from gpsguard.runtime.gps_source import (
    GPS_BACKOFF,
    GPSD_READ_TIMEOUT_S,
    GpsdLines,
    GpsdLink,
    GpsLink,
    GpsSource,
)
from gpsguard_tools.nmea_writer import format_gga, format_rmc

RATE = 200.0
"""The scripted sources run on a clock 200x faster than real time: 10 s of backoff is 50 ms."""


class ScriptedLink:
    """Delivers ``chunks`` one per read, then fails as an unplugged device does — or, if
    ``then_silent``, stays open and returns nothing, each read after the read timeout."""

    def __init__(self, chunks: list[bytes], then_silent: bool = False,
                 clock: ScaledClock | None = None) -> None:
        self.chunks = list(chunks)
        self.then_silent = then_silent
        self.rate = clock.rate if clock is not None else 1.0
        self.closed = False
        self.empty_reads = 0

    def read(self) -> bytes:
        if self.chunks:
            return self.chunks.pop(0)
        if not self.then_silent:
            raise OSError(5, "Input/output error")
        self.empty_reads += 1
        threading.Event().wait(GPSD_READ_TIMEOUT_S / self.rate)  # the socket's read timeout
        return b""

    def close(self) -> None:
        self.closed = True


class Device:
    """What each open attempt finds: None (no device: ENOENT) or a link with its chunks."""

    def __init__(self, script: list[list[bytes] | None], clock: ScaledClock,
                 then_silent: bool = False) -> None:
        self.script: Iterator[list[bytes] | None] = iter(script)
        self.clock = clock
        self.then_silent = then_silent
        self.opened_at: list[float] = []
        self.links: list[ScriptedLink] = []

    def open(self) -> GpsLink:
        self.opened_at.append(self.clock.monotonic())
        step = next(self.script, None)
        if step is None:
            raise FileNotFoundError(2, "No such file or directory", "/dev/gps0")
        link = ScriptedLink(step, self.then_silent, self.clock)
        self.links.append(link)
        return link


def run_source(device: Device, clock: ScaledClock, stop_after_bytes: bytes,
               timeout_s: float = 20.0, silent_after_s: float | None = None,
               name: str = "/dev/gps0") -> tuple[GpsSource, list[bytes], list[bool]]:
    """Run a source on ``device`` until ``stop_after_bytes`` arrived (or a real-time timeout)."""
    source = GpsSource(name, device.open, clock, silent_after_s=silent_after_s)
    stop = threading.Event()
    data: list[bytes] = []
    changes: list[bool] = []

    def on_data(chunk: bytes) -> None:
        data.append(chunk)
        if chunk == stop_after_bytes:
            stop.set()

    thread = threading.Thread(target=source.run, args=(stop, on_data, changes.append))
    thread.start()
    thread.join(timeout_s)
    stop.set()
    thread.join(5.0)
    assert not thread.is_alive()
    return source, data, changes


def test_backoff_doubles_from_half_a_second_up_to_ten() -> None:
    assert [GPS_BACKOFF.delay_s(k) for k in range(8)] == [0.5, 1.0, 2.0, 4.0, 8.0, 10.0, 10.0, 10.0]
    assert GPS_BACKOFF.delay_s(10_000) == 10.0


def test_a_device_that_vanishes_and_comes_back_is_reopened_and_logged_once_per_outage(
        caplog: pytest.LogCaptureFixture) -> None:
    clock = ScaledClock(0.0, RATE)
    device = Device([[b"a", b"b"], None, None, None, None, [b"c", b"end"]], clock)
    with caplog.at_level(logging.DEBUG, logger="gpsguard"):
        source, data, changes = run_source(device, clock, b"end")
    assert data == [b"a", b"b", b"c", b"end"]
    assert changes == [True, False, True]
    assert all(link.closed for link in device.links)
    assert (source.stats.connects, source.stats.reconnects, source.stats.outages) == (2, 1, 1)
    assert source.stats.failed_opens == 4
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert errors == ["GPS /dev/gps0 lost: [Errno 5] Input/output error; reconnecting"]
    # lost, then reopen attempts after 0.5, 1, 2, 4 and 8 s: back 15.5 s after the loss
    gaps = [b - a for a, b in zip(device.opened_at, device.opened_at[1:], strict=False)]
    for gap, delay in zip(gaps, (0.5, 1.0, 2.0, 4.0, 8.0), strict=True):
        assert gap >= delay * 0.999
    assert source.stats.last_outage_s is not None and source.stats.last_outage_s >= 15.5 * 0.999


def test_a_device_missing_at_start_is_waited_for() -> None:
    clock = ScaledClock(0.0, RATE)
    device = Device([None, None, [b"end"]], clock)
    source, data, changes = run_source(device, clock, b"end")
    assert data == [b"end"] and changes == [True]
    assert source.stats.reconnects == 1 and source.stats.failed_opens == 2


def test_a_link_that_opens_but_fails_at_once_backs_off_instead_of_spinning() -> None:
    clock = ScaledClock(0.0, RATE)
    device = Device([[]] * 7 + [[b"end"]], clock)
    _, data, changes = run_source(device, clock, b"end")
    assert data == [b"end"]
    assert changes == [True, False] * 7 + [True]
    gaps = [b - a for a, b in zip(device.opened_at, device.opened_at[1:], strict=False)]
    for gap, delay in zip(gaps, (1.0, 2.0, 4.0, 8.0, 10.0, 10.0, 10.0), strict=True):
        assert gap >= delay * 0.999


def test_stop_ends_the_source_while_it_waits_for_the_device() -> None:
    clock = ScaledClock(0.0, 1.0)  # real time: a 10 s backoff must not delay the stop
    source = GpsSource("/dev/gps0", Device([None] * 100, clock).open, clock)
    stop = threading.Event()
    thread = threading.Thread(target=source.run, args=(stop, lambda _: None, lambda _: None))
    thread.start()
    stop.set()
    thread.join(2.0)
    assert not thread.is_alive()


GPSD = "gpsd://127.0.0.1:2947"


def test_a_link_silent_for_the_limit_is_reopened_with_backoff_and_logged_once(
        caplog: pytest.LogCaptureFixture) -> None:
    clock = ScaledClock(0.0, RATE)
    device = Device([[b"a"], [], [], [b"end"]], clock, then_silent=True)
    with caplog.at_level(logging.DEBUG, logger="gpsguard"):
        source, data, changes = run_source(device, clock, b"end", silent_after_s=4.5, name=GPSD)
    assert data == [b"a", b"end"]
    assert changes == [True, False, True, False, True, False, True]
    assert all(link.closed for link in device.links)
    stats = source.stats
    assert (stats.silences, stats.outages, stats.reconnects) == (3, 1, 1)
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1, errors
    prefix, suffix = f"GPS {GPSD} lost: nothing received for ", " s; reconnecting"
    assert errors[0].startswith(prefix) and errors[0].endswith(suffix), errors
    assert float(errors[0].removeprefix(prefix).removesuffix(suffix)) >= 4.5
    # each silent link was held for the limit, then the backoff: 0.5 s after the link that
    # delivered, then 1 and 2 s after the links that never did
    gaps = [b - a for a, b in zip(device.opened_at, device.opened_at[1:], strict=False)]
    for gap, delay in zip(gaps, (0.5, 1.0, 2.0), strict=True):
        assert gap >= (4.5 + delay) * 0.999
    assert stats.last_outage_s is not None and stats.last_outage_s >= (4.5 + 1.0 + 2.0) * 0.999


def test_without_a_limit_a_silent_link_is_kept_open() -> None:
    clock = ScaledClock(0.0, RATE)
    link = ScriptedLink([b"a"], then_silent=True, clock=clock)
    source = GpsSource("/dev/gps0", lambda: link, clock)
    stop = threading.Event()
    changes: list[bool] = []
    thread = threading.Thread(target=source.run, args=(stop, lambda _: None, changes.append))
    thread.start()
    try:
        while link.empty_reads < 1000 and thread.is_alive():  # 50 s of daemon time, silent
            threading.Event().wait(0.01)
    finally:
        stop.set()
        thread.join(5.0)
    assert changes == [True]  # never reported down: closed only by the stop
    assert source.stats.silences == 0 and source.stats.outages == 0


class FakeGpsd:
    """A loopback TCP server speaking gpsd's protocol: per connection, after the client's
    WATCH it sends gpsd's VERSION and WATCH replies, then the connection's script of NMEA
    and, once that is sent, nothing more — the connection stays open until the client
    closes it."""

    def __init__(self, scripts: list[bytes]) -> None:
        self.scripts = list(scripts)
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = int(self.server.getsockname()[1])
        self.watches: list[bytes] = []
        self.closed_by_client = 0
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while self.scripts:
            conn, _ = self.server.accept()
            with conn:
                self.watches.append(conn.recv(4096))
                conn.sendall(b'{"class":"VERSION","release":"3.25","proto_major":3}\r\n'
                             b'{"class":"WATCH","enable":true,"nmea":true}\r\n'
                             + self.scripts.pop(0))
                while conn.recv(4096):  # silent, until the client hangs up
                    pass
                self.closed_by_client += 1

    def close(self) -> None:
        self.server.close()


def test_a_gpsd_connection_that_stays_up_but_sends_no_nmea_is_reconnected() -> None:
    gpsd = FakeGpsd([_epoch(0) + _epoch(1), _epoch(2)])
    clock = SystemClock()
    source = GpsSource("gpsd", lambda: GpsdLink("127.0.0.1", gpsd.port), clock,
                       silent_after_s=0.5)
    stop = threading.Event()
    reader = NmeaReader()
    changes: list[bool] = []
    got_second = threading.Event()

    def on_data(data: bytes) -> None:
        reader.feed(data, clock.monotonic())
        if b"120002" in data:
            got_second.set()

    thread = threading.Thread(target=source.run, args=(stop, on_data, changes.append))
    thread.start()
    try:
        assert got_second.wait(30.0), (changes, source.stats)
    finally:
        stop.set()
        thread.join(5.0)
        gpsd.close()
    assert changes == [True, False, True]
    assert gpsd.closed_by_client >= 1  # the silent connection was ours to close
    assert all(w.startswith(b"?WATCH=") for w in gpsd.watches) and len(gpsd.watches) == 2
    assert (source.stats.silences, source.stats.reconnects) == (1, 1)
    assert reader.stats.bad_sentences == 0 and reader.stats.garbage_bytes == 0


def _epoch(second: int) -> bytes:
    utc = datetime(2024, 5, 1, 12, 0, second, tzinfo=UTC)
    return (format_rmc(utc, 48.1, 11.5, 10.0, 90.0) + format_gga(utc, 48.1, 11.5)).encode()


def test_after_a_cut_the_reader_does_not_glue_the_old_sentence_to_the_new_stream() -> None:
    old, new = _epoch(1), _epoch(2)
    cut_old = old[:old.index(b",", 7)]            # "$GPRMC,120001.00" and the cable is pulled
    cut_new = new[new.index(b",", 7):]            # plugged back while the receiver is mid-sentence
    glued = NmeaReader()
    glued.feed(_epoch(0), 0.0)
    glued.feed(cut_old, 0.05)
    glued.feed(cut_new, 5.0)
    assert glued.stats.checksum_errors == 1  # what a reader that is not told about the cut does

    reader = NmeaReader()
    epochs = reader.feed(_epoch(0), 0.0) + reader.feed(cut_old, 0.05)
    epochs += reader.link_lost()
    assert reader.buffered_bytes == 0
    epochs += reader.feed(cut_new, 5.0) + reader.flush(6.0)
    assert [e.utc_time_s for e in epochs] == [43200.0, 43202.0]
    assert reader.stats.bad_by_kind["truncated"] == 1
    assert reader.stats.checksum_errors == 0
    assert reader.stats.garbage_bytes == len(cut_new[:cut_new.index(b"\r")].strip())


def test_link_lost_completes_the_pending_epoch() -> None:
    reader = NmeaReader()
    assert reader.feed(_epoch(0), 0.0) == []  # the epoch set is not learnt yet: still pending
    assert [e.utc_time_s for e in reader.link_lost()] == [43200.0]
    assert reader.link_lost() == []


def test_gpsd_json_lines_are_dropped_and_nmea_passed_whole_across_reads() -> None:
    lines = GpsdLines()
    rmc = format_rmc(datetime(2024, 5, 1, 12, tzinfo=UTC), 48.1, 11.5, 10.0, 90.0).encode()
    stream = (b'{"class":"VERSION","release":"3.22","proto_major":3,"proto_minor":14}\r\n'
              b'{"class":"DEVICES","devices":[]}\r\n' + rmc + b'{"class":"WATCH","enable":true}\r\n'
              + rmc)
    out = b"".join(lines.feed(stream[k:k + 7]) for k in range(0, len(stream), 7))
    assert out == rmc + rmc


def test_a_gpsd_line_without_end_is_dropped_once_it_is_too_long() -> None:
    lines = GpsdLines()
    assert lines.feed(b"x" * 70_000) == b""
    assert lines.overlong_lines == 1
    assert lines.feed(b"\r\n$GPTXT\r\n") == b"\r\n$GPTXT\r\n"


def test_losing_the_link_reports_gps_unavailable_at_once_and_ignores_older_fixes() -> None:
    states = StateTracker(gps_stale_s=1.5)
    states.on_fix(10.0)
    states.on_fix(10.1)
    states.on_epoch(10.0, can_stale=False)
    assert states.state is DaemonState.OK
    states.gps_link_lost(10.2)
    assert states.state is DaemonState.GPS_UNAVAILABLE
    states.on_epoch(10.1, can_stale=False)  # judged after its CAN data came
    assert states.state is DaemonState.GPS_UNAVAILABLE
    states.on_fix(10.15)  # placed before the loss
    assert states.state is DaemonState.GPS_UNAVAILABLE
    states.on_fix(11.0)  # after the reconnection
    assert states.state is DaemonState.OK
