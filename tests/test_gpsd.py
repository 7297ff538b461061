"""gpsd as the GPS source, against the real gpsd from Debian fed by gpsfake (package gpsd-clients).

Each test starts gpsfake on a free loopback port: gpsfake starts its own gpsd (``-P PORT``;
gpsd listens on loopback only unless given -G) and plays tests/data/nmea/ublox_10hz.nmea to it
through a pty, looping, paced like a receiver (``-S``). gpsguard connects as a plain TCP
client with the raw NMEA watch. Stopping gpsfake's process (SIGSTOP) silences the device
while gpsd and its connections stay up: a gpsd that has nothing to send.
"""

from __future__ import annotations

import os
import queue
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from gpsguard.config import load_config
from gpsguard.frames import FrameCodec
from gpsguard.nmea import NmeaReader
from gpsguard.runtime.assemble import build_daemon, gps_source
from gpsguard.runtime.clock import SystemClock
from gpsguard.runtime.gps_source import GPSD_SILENT_PERIODS

LOG = Path(__file__).parent / "data" / "nmea" / "ublox_10hz.nmea"
WAIT_S = 60.0
"""Generous real-time limit for anything gpsd does (start, first sentence), on a busy machine."""

pytestmark = pytest.mark.skipif(not shutil.which("gpsfake"),
                                reason="gpsfake not installed (apt-get install gpsd gpsd-clients)")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Gpsfake:
    """gpsfake (and its gpsd) in its own process group, so the test can take both down."""

    def __init__(self, port: int, log_path: Path) -> None:
        self.port = port
        self.log_path = log_path
        self.proc = subprocess.Popen(["gpsfake", "-q", "-S", "-P", str(port), str(LOG)],
                                     stdout=log_path.open("ab"), stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def wait_listening(self) -> float:
        """Block until gpsd accepts connections; returns when (time.monotonic())."""
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, "gpsfake exited"
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1.0).close()
                return time.monotonic()
            except OSError:
                threading.Event().wait(0.05)
        raise AssertionError(f"gpsd did not listen on {self.port} within {WAIT_S} s")

    def wait_device(self) -> None:
        """Block until gpsd has gpsfake's pty: gpsd listens before gpsfake adds it."""
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            if b'"path"' in self._devices():
                return
            threading.Event().wait(0.05)
        raise AssertionError(f"gpsd had no device within {WAIT_S} s: {self._devices()!r}")

    def _devices(self) -> bytes:
        """gpsd's reply to ?DEVICES (after its VERSION line), or what went wrong."""
        assert self.proc.poll() is None, "gpsfake exited"
        reply = b""
        try:
            with socket.create_connection(("127.0.0.1", self.port), timeout=1.0) as sock:
                sock.settimeout(1.0)
                sock.sendall(b"?DEVICES;\n")
                while b'"DEVICES"' not in reply:
                    chunk = sock.recv(4096)
                    if not chunk:
                        break
                    reply += chunk
        except OSError as exc:
            reply += f"(gpsd: {exc!r})".encode()
        return reply

    def diagnose(self) -> str:
        """What gpsfake and its gpsd say now, for a failure message: gpsfake's exit status,
        gpsd's device list (is the pty there, activated?) and the end of gpsfake's log."""
        status = self.proc.poll()
        reply = self._devices() if status is None else b"(gpsfake exited)"
        log = self.log_path.read_bytes()[-2000:]
        return (f"gpsfake exit status {status}; gpsd said {reply!r}; "
                f"gpsfake log ends {log!r}")

    def pause(self) -> None:
        """Stop feeding gpsd (gpsfake itself, not its gpsd): the device goes quiet."""
        os.kill(self.proc.pid, signal.SIGSTOP)

    def resume(self) -> None:
        os.kill(self.proc.pid, signal.SIGCONT)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGCONT)  # a paused gpsfake cannot take its SIGTERM
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(10.0)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10.0)


@pytest.fixture
def gpsfakes(tmp_path: Path) -> Iterator[list[Gpsfake]]:
    started: list[Gpsfake] = []
    yield started
    for fake in started:
        fake.stop()


def config_for(tmp_path: Path, port: int) -> Path:
    path = tmp_path / "gpsguard.toml"
    path.write_text(f"""
[can]
interface = "virtual"
channel = "gpsd-{os.getpid()}-{port}"
[gps]
source = "gpsd://127.0.0.1:{port}"
[log]
dir = "{tmp_path / 'log'}"
[state]
dir = "{tmp_path / 'state'}"
""")
    return path


def log_epoch_times() -> set[float]:
    reader = NmeaReader()
    epochs = reader.feed(LOG.read_bytes(), 0.0) + reader.flush(float("inf"))
    return {e.utc_time_s for e in epochs}


class Received:
    """What the GPS source delivered, in order: ("data", bytes) and ("link", up) items."""

    def __init__(self) -> None:
        self.items: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.reader = NmeaReader()
        self.epochs: list[float] = []

    def wait_link(self, up: bool) -> float:
        """Feed data until the link reports ``up``; returns when (time.monotonic())."""
        while True:
            kind, item = self.items.get(timeout=WAIT_S)
            if kind == "link" and item == up:
                if not up:
                    self.epochs += [e.utc_time_s for e in self.reader.link_lost()]
                return time.monotonic()
            if kind == "data":
                self.epochs += [e.utc_time_s for e in self.reader.feed(item, time.monotonic())]

    def wait_epochs(self, count: int, links: list[bool] | None = None) -> None:
        """Feed data until ``count`` more epochs; link changes are collected into ``links``
        (if given) or fail the test."""
        target = len(self.epochs) + count
        while len(self.epochs) < target:
            kind, item = self.items.get(timeout=WAIT_S)
            if kind == "link" and links is not None:
                if not item:
                    self.epochs += [e.utc_time_s for e in self.reader.link_lost()]
                links.append(item)
                continue
            assert kind == "data", (kind, item)
            self.epochs += [e.utc_time_s for e in self.reader.feed(item, time.monotonic())]


@pytest.mark.slow
def test_nmea_from_gpsd_arrives_whole_and_gpsd_going_away_is_reconnected(
        tmp_path: Path, gpsfakes: list[Gpsfake]) -> None:
    port = free_port()
    config = load_config(config_for(tmp_path, port))
    source = gps_source(config, SystemClock())
    assert source.name == f"gpsd://127.0.0.1:{port}"
    gpsfakes.append(Gpsfake(port, tmp_path / "gpsfake.log"))
    gpsfakes[0].wait_listening()
    gpsfakes[0].wait_device()  # what is tested is the client, not gpsd's late devices
    got = Received()
    stop = threading.Event()
    thread = threading.Thread(target=source.run, daemon=True, args=(
        stop, lambda data: got.items.put(("data", data)), lambda up: got.items.put(("link", up))))
    thread.start()
    try:
        got.wait_link(True)
        try:
            got.wait_epochs(20)
        except queue.Empty:  # seen once in a clean-clone CI run (2026-12-18): connected, nothing for 60 s
            raise AssertionError(f"no NMEA from gpsd within {WAIT_S} s; "
                                 f"{gpsfakes[0].diagnose()}") from None
        gpsfakes[0].stop()
        lost_at = got.wait_link(False)
        threading.Event().wait(2.0)  # gpsd stays away for a while: connections are refused
        gpsfakes.append(Gpsfake(port, tmp_path / "gpsfake.log"))
        listening_at = gpsfakes[1].wait_listening()
        up_at = got.wait_link(True)
        got.wait_epochs(20)
    finally:
        stop.set()
        thread.join(5.0)
    print(f"gpsd down {listening_at - lost_at:.2f} s; connected {up_at - listening_at:.2f} s after "
          f"the new gpsd listened; outage {source.stats.last_outage_s:.2f} s")
    assert not thread.is_alive()
    assert (source.stats.outages, source.stats.reconnects) == (1, 1)
    assert source.stats.failed_opens >= 1  # refused while gpsd was away
    # the epochs are the log's own, and nothing of gpsd's JSON reached the NMEA reader
    assert set(got.epochs) <= log_epoch_times()
    assert got.reader.stats.bad_sentences == 0
    assert got.reader.stats.garbage_bytes == 0
    assert got.reader.stats.sentences["GGA"] >= 40


@pytest.mark.slow
def test_a_gpsd_that_stays_connected_but_sends_no_nmea_is_reconnected(
        tmp_path: Path, gpsfakes: list[Gpsfake]) -> None:
    port = free_port()
    config = load_config(config_for(tmp_path, port))
    source = gps_source(config, SystemClock())
    silent_after_s = config.gps.stale_after_s * GPSD_SILENT_PERIODS
    assert source.silent_after_s == silent_after_s
    gpsfakes.append(Gpsfake(port, tmp_path / "gpsfake.log"))
    gpsfakes[0].wait_listening()
    gpsfakes[0].wait_device()
    got = Received()
    stop = threading.Event()
    thread = threading.Thread(target=source.run, daemon=True, args=(
        stop, lambda data: got.items.put(("data", data)), lambda up: got.items.put(("link", up))))
    thread.start()
    try:
        got.wait_link(True)
        got.wait_epochs(10)
        gpsfakes[0].pause()
        paused_at = time.monotonic()
        lost_at = got.wait_link(False)
        gpsfakes[0].resume()
        links: list[bool] = []
        got.wait_epochs(10, links)
    finally:
        stop.set()
        thread.join(5.0)
    print(f"silent for {lost_at - paused_at:.2f} s before the reconnect (limit {silent_after_s} s); "
          f"link changes after: {links}; outage {source.stats.last_outage_s:.2f} s")
    assert not thread.is_alive()
    assert gpsfakes[0].proc.poll() is None  # gpsd never went away: only its NMEA did
    assert lost_at - paused_at >= silent_after_s - 0.5  # what was in flight when paused may trail
    assert links and links[-1] is True
    assert source.stats.silences >= 1 and (source.stats.outages, source.stats.reconnects) == (1, 1)
    assert set(got.epochs) <= log_epoch_times()


@pytest.mark.slow
def test_the_daemon_built_from_a_gpsd_config_reports_a_gps_fix(tmp_path: Path,
                                                               gpsfakes: list[Gpsfake]) -> None:
    port = free_port()
    gpsfakes.append(Gpsfake(port, tmp_path / "gpsfake.log"))
    config = load_config(config_for(tmp_path, port))
    codec = FrameCodec(None, config.output.alert_id, config.output.status_id)
    fix = threading.Event()

    class StatusWatch(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            if msg.arbitration_id == codec.status_id and codec.decode(msg)["GPS_FIX"]:
                fix.set()

    listener_bus = can.Bus(interface="virtual", channel=config.can.channel)
    notifier = can.Notifier(listener_bus, [StatusWatch()])
    daemon_bus = can.Bus(interface="virtual", channel=config.can.channel)
    daemon = build_daemon(config, daemon_bus, SystemClock())
    worker = threading.Thread(target=daemon.run)
    worker.start()
    try:
        assert fix.wait(WAIT_S), "no STATUS with GPS_FIX = 1 from gpsd's NMEA"
    finally:
        daemon.stop()
        worker.join(10.0)
        notifier.stop()
        listener_bus.shutdown()
        daemon_bus.shutdown()
    assert not worker.is_alive()
    assert daemon.nmea.stats.valid_fixes > 0
    assert daemon.nmea.stats.garbage_bytes == 0 and daemon.nmea.stats.bad_sentences == 0
