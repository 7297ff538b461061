"""The GPS input: one link (a serial port, or a gpsd connection), reopened whenever it goes away.

``GpsSource`` owns the policy — open, read, close, reopen with capped exponential backoff,
log once per outage, count reconnects — and tells its caller when the link goes down and
comes back, so the NMEA reader can drop a cut sentence and the pipeline can treat the gap
as a GPS outage. A link (``SerialLink``, ``GpsdLink``) does only its own I/O: it opens in
its constructor, ``read`` returns what arrived (``b""`` after a short timeout) and raises
``OSError`` once the device or the connection is gone.

A source given ``silent_after_s`` also counts a link that stays open but delivers nothing
for that long as lost. gpsd needs it: its TCP connection stays up while gpsd itself has
lost the device, or hangs, or the watch went missing; a fresh connection asks again. A
serial port is not given it — a receiver there sends sentences even without a fix, so a
silent port is a quiet receiver, and reopening the port would not make it talk.
"""

from __future__ import annotations

import logging
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from gpsguard.runtime.backoff import Backoff
from gpsguard.runtime.clock import Clock

log = logging.getLogger("gpsguard")

SERIAL_READ_TIMEOUT_S = 0.05
GPSD_CONNECT_TIMEOUT_S = 2.0
GPSD_READ_TIMEOUT_S = 0.05
GPSD_WATCH = b'?WATCH={"enable":true,"nmea":true};\n'
"""gpsd's raw NMEA watch: the device's sentences as received, plus gpsd's JSON replies."""
GPSD_MAX_LINE_BYTES = 65_536
"""A gpsd line longer than this is not NMEA nor a reply we expect; it is dropped."""
GPSD_SILENT_PERIODS = 3.0
"""A gpsd link silent for this many ``gps.stale_after_s`` is closed and reopened. One period
already shows the GPS as unavailable; a reconnect costs more than that (gpsd reactivates
and probes the device for a new watch, which takes seconds), so waiting a few periods
keeps a slow gpsd from being reconnected in a loop, and still recovers within seconds."""


class GpsLink(Protocol):
    """One open connection to the GPS receiver."""

    def read(self) -> bytes:
        """Bytes received (``b""`` after a short timeout); raises OSError once the link is gone."""
        ...

    def close(self) -> None: ...


GPS_BACKOFF = Backoff(first_s=0.5, max_s=10.0)
"""Reopening a lost GPS link, in daemon-clock seconds: 0.5 s doubling to 10 s."""


@dataclass
class SourceStats:
    connects: int = 0
    reconnects: int = 0
    """Links that delivered after a lost, silent or missing one (the first link is not one)."""
    outages: int = 0
    """Times a link that had delivered was lost or fell silent."""
    silences: int = 0
    """Links closed because they delivered nothing for ``silent_after_s``."""
    failed_opens: int = 0
    last_outage_s: float | None = None
    """Daemon-clock seconds from losing the link (or starting without it) to bytes again."""
    outage_s: list[float] = field(default_factory=list)
    """Every completed outage, in order (kept short: the last 100)."""


class GpsSource:
    """Opens a GPS link with ``opener``, reads it, and reopens it after a loss, with backoff.

    ``silent_after_s`` (daemon-clock seconds, None: never): a link that delivers nothing
    for this long is closed and reopened as if lost."""

    def __init__(self, name: str, opener: Callable[[], GpsLink], clock: Clock,
                 backoff: Backoff | None = None, silent_after_s: float | None = None) -> None:
        self.name = name
        self.opener = opener
        self.clock = clock
        self.backoff = backoff if backoff is not None else GPS_BACKOFF
        self.silent_after_s = silent_after_s
        self.stats = SourceStats()
        self._down_since: float | None = None
        """When the current outage began (None while a link delivers)."""
        self._outage_logged = False
        """The current outage has had its one log line at error level."""

    def run(self, stop: threading.Event, on_data: Callable[[bytes], None],
            on_link: Callable[[bool], None]) -> None:
        """Until ``stop`` is set: ``on_data(bytes)`` for what arrives, ``on_link(up)`` on changes."""
        attempt = 0
        self._down_since = self.clock.monotonic()
        while not stop.is_set():
            link = self._open()
            if link is None:
                attempt += 1
                stop.wait(self.backoff.delay_s(attempt - 1) / self.clock.rate)
                continue
            self.stats.connects += 1
            on_link(True)
            delivered = self._pump(link, stop, on_data)
            if stop.is_set():
                return
            on_link(False)
            # a link that opens but fails before delivering anything must not spin: keep backing off
            attempt = 0 if delivered else attempt + 1
            stop.wait(self.backoff.delay_s(attempt) / self.clock.rate)
            attempt += 1

    def _open(self) -> GpsLink | None:
        try:
            return self.opener()
        except (OSError, ValueError) as exc:
            self.stats.failed_opens += 1
            if not self._outage_logged:
                self._outage_logged = True
                log.error("GPS %s unavailable: %s; retrying every %g-%g s", self.name, exc,
                          self.backoff.first_s, self.backoff.max_s)
            else:
                log.debug("GPS %s still unavailable: %s", self.name, exc)
            return None

    def _delivering(self, now_s: float) -> None:
        """The first bytes since the link was lost (or since the start): the outage is over."""
        down_since, self._down_since, self._outage_logged = self._down_since, None, False
        if down_since is None:
            return
        if self.stats.connects == 1 and self.stats.failed_opens == 0:
            log.info("GPS %s open", self.name)
            return
        self.stats.reconnects += 1
        outage_s = now_s - down_since
        self.stats.last_outage_s = outage_s
        self.stats.outage_s = [*self.stats.outage_s[-99:], outage_s]
        log.warning("GPS %s back after %.1f s without it", self.name, outage_s)

    def _lost(self, why: str, delivered: bool, now_s: float) -> None:
        """The link failed or fell silent: logged once per outage, however many links fail."""
        if delivered:
            self.stats.outages += 1
            self._down_since = now_s
        if self._outage_logged:
            log.debug("GPS %s lost again: %s", self.name, why)
            return
        self._outage_logged = True
        log.error("GPS %s lost: %s; reconnecting", self.name, why)

    def _pump(self, link: GpsLink, stop: threading.Event, on_data: Callable[[bytes], None]) -> bool:
        """Read until the link fails, falls silent, or ``stop``; True if it delivered any bytes."""
        delivered = False
        last_s = self.clock.monotonic()
        try:
            while not stop.is_set():
                data = link.read()
                now_s = self.clock.monotonic()
                if data:
                    if not delivered:
                        delivered = True
                        self._delivering(now_s)
                    last_s = now_s
                    on_data(data)
                elif self.silent_after_s is not None and now_s - last_s >= self.silent_after_s:
                    self.stats.silences += 1
                    self._lost(f"nothing received for {now_s - last_s:.1f} s", delivered, now_s)
                    break
        except OSError as exc:
            self._lost(str(exc), delivered, self.clock.monotonic())
        finally:
            try:
                link.close()
            except OSError as exc:
                log.debug("closing GPS %s: %s", self.name, exc)
        return delivered


class SerialLink:
    """A serial port, opened on construction: a device path, or a pyserial URL (``socket://``)."""

    def __init__(self, port: str, baud: int) -> None:
        import serial

        self.port: Any = serial.serial_for_url(port, baud, timeout=SERIAL_READ_TIMEOUT_S)

    def read(self) -> bytes:
        data: bytes = self.port.read(max(1, self.port.in_waiting))
        return data

    def close(self) -> None:
        self.port.close()


class GpsdLink:
    """A TCP client of gpsd with the raw NMEA watch; passes on the NMEA lines only.

    gpsd interleaves its JSON replies (VERSION, DEVICES, WATCH, ERROR) with the sentences;
    they are whole lines beginning with ``{`` and are dropped.
    """

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.create_connection((host, port), timeout=GPSD_CONNECT_TIMEOUT_S)
        try:
            self.sock.settimeout(GPSD_READ_TIMEOUT_S)
            self.sock.sendall(GPSD_WATCH)
        except OSError:
            self.sock.close()
            raise
        self.lines = GpsdLines()

    def read(self) -> bytes:
        try:
            chunk = self.sock.recv(4096)
        except TimeoutError:
            return b""
        if not chunk:
            raise ConnectionError("gpsd closed the connection")
        return self.lines.feed(chunk)

    def close(self) -> None:
        self.sock.close()


class GpsdLines:
    """Splits gpsd's output into lines; returns the NMEA ones, drops JSON and overlong lines."""

    def __init__(self) -> None:
        self._partial = bytearray()
        self.overlong_lines = 0

    def feed(self, chunk: bytes) -> bytes:
        self._partial += chunk
        end = self._partial.rfind(b"\n")
        if end < 0:
            if len(self._partial) > GPSD_MAX_LINE_BYTES:
                self.overlong_lines += 1
                self._partial.clear()
            return b""
        complete = bytes(self._partial[:end + 1])
        del self._partial[:end + 1]
        return b"".join(line for line in complete.splitlines(keepends=True)
                        if not line.lstrip().startswith(b"{"))
