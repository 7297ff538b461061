"""The daemon's steady-state CPU and memory, beside peers that receive the same frames.

The daemon runs in-process with the demo's harness (``demo.run_events``), as in
``bench_daemon``; its CPU is its own threads' CPU clocks. Over the same measured stretch
(after ``WARMUP_S``), peers receive the frames the daemon's CAN filters pass, on the same bus:

- ``can.logger``, python-can's own logger (``python -m can.logger``), writing a candump-style
  ``.log``: the floor for any python-can consumer. On a python-can ``virtual`` bus, which no
  other process can reach, it runs in this process, on its main thread, the replay and the
  daemon on threads beside it; its CPU is the main thread's CPU clock. On SocketCAN it is a
  process of its own, as a user runs it.
- ``candump`` (can-utils), the C floor, a process of its own; SocketCAN only (vcan in the
  bench VM).

A process's CPU is read from ``/proc`` (clock ticks). Each peer's frames are the lines of its
log, so the report says what it received beside the frames replayed.
"""

from __future__ import annotations

import contextlib
import io
import os
import select
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from gpsguard_tools.bench_daemon import HEAVY, WARMUP_S, _instrumented, _Probe, _thread_cpu_s
from gpsguard_tools.bench_proc import cpu_seconds, memory_mb

CAN_LOGGER = "can.logger"
CANDUMP = "candump"
PEER_READY_TIMEOUT_S = 120.0
"""A Python start takes ~13 s in the emulated bench VM, several times that when it is busy."""


def logger_filters(filters: list[dict[str, Any]]) -> list[str]:
    """The daemon's python-can filters as ``can.logger --filter`` arguments (``ID:MASK``)."""
    return [f"{f['can_id']:X}:{f['can_mask']:X}" for f in filters]


def candump_spec(channel: str, filters: list[dict[str, Any]]) -> str:
    """``candump``'s interface argument with the daemon's filters (8 hex digits: extended)."""
    return ",".join([channel] + [f"{f['can_id']:08X}:{f['can_mask']:08X}" if f.get("extended")
                                 else f"{f['can_id']:03X}:{f['can_mask']:03X}" for f in filters])


@dataclass
class Peer:
    """One peer receiver: its log and how to read its CPU seconds so far."""

    name: str
    log: Path
    thread_ident: int | None = None
    process: subprocess.Popen[bytes] | None = None
    marks: dict[str, float] = field(default_factory=dict)

    def cpu_s(self) -> float:
        if self.process is not None:
            return cpu_seconds(self.process.pid)
        assert self.thread_ident is not None
        return time.clock_gettime(time.pthread_getcpuclockid(self.thread_ident))

    def frames(self) -> int:
        try:
            return sum(1 for line in self.log.read_text().splitlines() if line.strip())
        except OSError:
            return 0


class _Connected(io.TextIOBase):
    """can.logger's stdout, passed on to stderr; ``ready`` is set once it says its bus is open."""

    def __init__(self) -> None:
        self.ready = threading.Event()

    def write(self, text: str) -> int:
        if "Connected to" in text:
            self.ready.set()
        return sys.stderr.write(text)


def _run_can_logger(argv: list[str], out: _Connected) -> None:
    """``can.logger``'s own ``main`` on this (the main) thread, until SIGINT."""
    import can.logger

    saved = sys.argv
    sys.argv = ["can.logger", *argv]
    try:
        with contextlib.redirect_stdout(out):  # type: ignore[type-var]
            can.logger.main()
    finally:
        sys.argv = saved


def _start_process_peers(out: Path, channel: str, filters: list[dict[str, Any]],
                         peers: list[Peer]) -> None:
    """can.logger, and candump where can-utils is installed, on ``channel``; each is added
    to ``peers`` as it starts, so that whoever stops them finds it even if this fails."""
    logger_log = out / "can-logger.log"
    # -u: it says it is connected on a pipe, which would otherwise hold the line until exit
    command = [sys.executable, "-u", "-m", "can.logger", "-i", "socketcan", "-c", channel,
               "-f", str(logger_log), "--filter", *logger_filters(filters)]
    logger = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    peers.append(Peer(CAN_LOGGER, logger_log, process=logger))
    # its imports take seconds on a slow machine: they must be over before the replay starts
    assert logger.stdout is not None
    _wait_for_line(logger.stdout, b"Can Logger", PEER_READY_TIMEOUT_S)
    candump = shutil.which("candump")
    if candump is not None:
        candump_log = out / "candump.log"
        with open(candump_log, "wb") as log:
            peers.append(Peer(CANDUMP, candump_log, process=subprocess.Popen(
                [candump, "-L", candump_spec(channel, filters)], stdout=log,
                stderr=subprocess.DEVNULL)))


def _wait_for_line(stream: IO[bytes], start: bytes, timeout_s: float) -> None:
    """Read ``stream`` until a line starts with ``start``; loud if it does not within
    ``timeout_s``. The stream stays open (closed when the peer is stopped): a closed pipe
    would end can.logger at its next line."""
    deadline = time.monotonic() + timeout_s
    seen = b""
    while time.monotonic() < deadline:
        ready, _, _ = select.select([stream], [], [], max(0.0, deadline - time.monotonic()))
        if not ready:
            break
        chunk = os.read(stream.fileno(), 4096)
        if not chunk:
            break
        seen += chunk
        if any(line.startswith(start) for line in seen.splitlines()):
            return
    raise RuntimeError(f"can.logger did not say {start.decode()!r} within {timeout_s:g} s; "
                       f"it said {seen.decode(errors='replace')!r}")


def _stop_process_peers(peers: list[Peer]) -> None:
    for peer in peers:
        if peer.process is not None:
            peer.process.send_signal(signal.SIGINT)
    for peer in peers:
        if peer.process is not None:
            try:
                peer.process.communicate(timeout=10.0)
            except subprocess.TimeoutExpired:
                peer.process.kill()
                peer.process.communicate()


class _Meter:
    """Marks the measured stretch on the replay's NMEA writes: the daemon's threads' CPU, the
    peers' CPU, the process's CPU and memory at its start and end; RSS once a second."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.probe = _Probe()
        self.peers: list[Peer] = []
        self.marks: dict[str, dict[str, float]] = {}
        self.thread_cpu: dict[str, dict[str, float]] = {}
        self.rss: list[tuple[float, float]] = []

    def _mark(self, name: str) -> None:
        daemon = self.probe.daemon
        threads = _thread_cpu_s([t for t in (self.probe.loop_thread, *daemon._threads)
                                 if t is not None])
        for peer in self.peers:
            peer.marks[name] = peer.cpu_s()
        self.marks[name] = {"wall_s": time.monotonic(), "daemon_cpu_s": sum(threads.values()),
                            "process_cpu_s": time.process_time(), **memory_mb()}
        self.thread_cpu[name] = threads

    def sample(self, t_rel_s: float, data: bytes) -> bytes:
        if t_rel_s >= WARMUP_S and "start" not in self.marks:
            self._mark("start")
        elif t_rel_s >= WARMUP_S + self.seconds and "end" not in self.marks:
            self._mark("end")
        if not self.rss or t_rel_s - self.rss[-1][0] >= 1.0:
            self.rss.append((t_rel_s, memory_mb()["VmRSS"]))
        return data


class _PeerStart:
    """The daemon's config for ``run_events``; with peers, it starts them first, on the
    config's bus with the daemon's filters, and returns once they are ready: before the
    daemon's bus opens and the replay starts."""

    def __init__(self, meter: _Meter, socketcan: str | None, peers: bool) -> None:
        self.meter = meter
        self.socketcan = socketcan
        self.peers = peers
        self.channel = ""
        self.filters: list[dict[str, Any]] = []
        self.bus_known = threading.Event()
        self.logger_out = _Connected()

    def config_text(self, channel: str, port: str, folder: Path) -> str:
        from gpsguard.config import load_config
        from gpsguard.runtime.assemble import input_decoder
        from gpsguard_tools.demo import demo_config_text

        text = demo_config_text(folder, channel, port)
        if self.socketcan is not None:
            text = text.replace('interface = "virtual"', 'interface = "socketcan"', 1)
        if not self.peers:
            return text
        (folder / "peer.toml").write_text(text)
        self.channel = channel
        self.filters = input_decoder(load_config(folder / "peer.toml")).filters()
        if self.socketcan is not None:
            _start_process_peers(folder, channel, self.filters, self.meter.peers)
        else:  # the main thread runs can.logger on the channel
            self.bus_known.set()
            if not self.logger_out.ready.wait(PEER_READY_TIMEOUT_S):
                raise RuntimeError("can.logger did not open its bus")
        return text

    def logger_argv(self, log: Path) -> list[str]:
        return ["-i", "virtual", "-c", self.channel, "-f", str(log), "--filter",
                *logger_filters(self.filters)]


def steady_child(seconds: float, seed: int, out: Path, socketcan: str | None = None,
                 peers: bool = True) -> dict[str, Any]:
    """CPU and memory over ``seconds`` of 100 Hz speed + 100 Hz yaw rate + 10 Hz GPS; with
    ``peers``, the peers' CPU over the same stretch (run from a process's main thread)."""
    from gpsguard.frames import FrameCodec
    from gpsguard_tools.demo import run_events
    from gpsguard_tools.replay import drive_events
    from gpsguard_tools.replay_cli import attacked_track
    from gpsguard_tools.synth import synthesize_drive

    drive = synthesize_drive(seed, (WARMUP_S + seconds + 3.0) / 60.0)
    events = list(drive_events(drive, attacked_track(drive, [], 10.0), FrameCodec()))
    before_run = memory_mb()
    meter = _Meter(seconds)
    start = _PeerStart(meter, socketcan, peers)
    in_process_logger = peers and socketcan is None
    logger_started = threading.Event()
    result: list[Any] = []
    failure: list[BaseException] = []
    main_ident = threading.main_thread().ident
    assert main_ident is not None

    def replay() -> None:
        try:
            with _instrumented(meter.probe, stamp_epochs=False):
                result.append(run_events(out, 1.0, start.config_text, events, [], meter.sample,
                                         announce=False, socketcan=socketcan))
        except BaseException as error:  # reported by the main thread
            failure.append(error)
        finally:
            start.bus_known.set()
            if logger_started.is_set():
                signal.pthread_kill(main_ident, signal.SIGINT)  # ends can.logger's loop

    worker = threading.Thread(target=replay, name="bench-replay")
    worker.start()
    try:
        if in_process_logger and start.bus_known.wait() and not failure:
            log = out / "can-logger.log"
            meter.peers.append(Peer(CAN_LOGGER, log, thread_ident=main_ident))
            logger_started.set()
            _run_can_logger(start.logger_argv(log), start.logger_out)
    except KeyboardInterrupt:
        pass  # the replay ended before can.logger was in its loop
    finally:
        while worker.is_alive():
            # can.logger ended of itself: the replay's SIGINT may come here
            with contextlib.suppress(KeyboardInterrupt):
                worker.join()
        _stop_process_peers(meter.peers)
    if failure:
        raise RuntimeError(f"steady-state replay failed: {failure[0]!r}") from failure[0]
    return _report(meter, before_run, result[0], socketcan)


def _report(meter: _Meter, before_run: dict[str, float], result: Any,
            socketcan: str | None) -> dict[str, Any]:
    marks, thread_cpu, rss, probe = meter.marks, meter.thread_cpu, meter.rss, meter.probe
    start, end = marks["start"], marks["end"]
    wall = end["wall_s"] - start["wall_s"]
    steady = [mb for t, mb in rss if t >= WARMUP_S]
    daemon_cpu = 100.0 * (end["daemon_cpu_s"] - start["daemon_cpu_s"]) / wall
    peer_report = {}
    for peer in meter.peers:
        cpu = 100.0 * (peer.marks["end"] - peer.marks["start"]) / wall
        peer_report[peer.name] = {
            "cpu_percent": cpu, "frames_logged": peer.frames(),
            "daemon_cpu_ratio": daemon_cpu / cpu if cpu > 0 else None,
            "how": "this process's main thread" if peer.process is None else "its own process"}
    return {
        "seconds": wall, "can_bus": f"socketcan {socketcan}" if socketcan else "python-can virtual",
        "can_frames": result.facts["frames"], "gps_epochs": result.facts["epochs"],
        "daemon_cpu_percent": daemon_cpu,
        "process_cpu_percent": 100.0 * (end["process_cpu_s"] - start["process_cpu_s"]) / wall,
        "daemon_thread_cpu_percent": {
            name: 100.0 * (cpu - thread_cpu["start"].get(name, 0.0)) / wall
            for name, cpu in thread_cpu["end"].items()},
        "peers": peer_report,
        "rss_mb_before_run": before_run["VmRSS"], "rss_mb_at_daemon_run": probe.rss_mb_at_run,
        "rss_mb_at_start": start["VmRSS"],
        "rss_growth_mb": max(mb for _, mb in rss) - probe.rss_mb_at_run,
        "rss_mb_at_end": end["VmRSS"], "rss_mb_max_steady": max(steady),
        "peak_rss_mb": memory_mb()["VmHWM"],
        "rss_mb_per_s": [(round(t, 1), round(mb, 2)) for t, mb in rss],
        "heavy_modules": sorted(m for m in sys.modules if m.split(".")[0] in HEAVY),
        "false_alarms": result.false_alarms,
    }
