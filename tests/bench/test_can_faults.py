"""CAN faults on real SocketCAN: ``gpsguard run`` on vcan0 while the bus misbehaves.

One drive replayed at real time (this process: the replayer, a pty GPS; candump listens),
with, in order:

1. the vehicle's frames stop for ``SILENT`` while the controller reports error-passive, then
   bus-off, then a restart (error frames, as a CAN controller sends them);
2. ``ip link set vcan0 down`` / ``up`` (``LINK_DOWN``): the daemon keeps its socket;
3. ``ip link delete vcan0`` and a new vcan0 (``UNPLUG``): a USB adapter unplugged and back;
   the daemon's socket on the old interface can never receive again, so it must reopen;
4. a small-bias attack after all of that (``ATTACK_ONSET_S``): detection still works.

The emulated VM can fall behind the drive: the replayer then skips overdue frames
(``replay.MAX_LATE_S``) and the STATUS checks leave out the moments after a gap it left.

Run through ``scripts/vcan-bench`` with the bench in one VM boot; skipped without vcan0.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import can
import pytest

from gpsguard.core.detector import AttackType
from gpsguard.frames import DaemonState, FrameCodec
from gpsguard.runtime.can_link import BACKOFF_MAX_S
from gpsguard.runtime.clock import SystemClock
from gpsguard_tools.replay import MAX_LATE_S, Replayer, drive_events
from gpsguard_tools.replay_cli import attacked_track, plan_attacks
from gpsguard_tools.score import Capture
from gpsguard_tools.synth import synthesize_drive

VCAN = "vcan0"
SILENT = (25.0, 40.0)
PASSIVE_AT_S, BUS_OFF_AT_S, RESTART_AT_S = 26.0, 28.0, 39.5
LINK_DOWN = (55.0, 63.0)
UNPLUG = (80.0, 88.0)
ATTACK_ONSET_S = 112.0
DRIVE_MIN = 2.5
GPS_STALE_S = 10.0
STALE_MARGIN_S = 3.0
"""After a change, how long STATUS may take to show it (0.25 s CAN wait, the 1 Hz period,
a slow emulated VM)."""
STOP_WITHIN_S = 20.0

pytestmark = pytest.mark.skipif(not Path(f"/sys/class/net/{VCAN}").exists(),
                                reason=f"no {VCAN} (run scripts/vcan-bench)")


def _ip(*args: str) -> None:
    subprocess.run(["ip", "link", *args], check=True)


def _error_frame(class_bits: int, status: int = 0) -> can.Message:
    return can.Message(arbitration_id=class_bits, is_error_frame=True, is_extended_id=False,
                       data=bytes([0, status, 0, 0, 0, 0, 0, 0]))


class FaultyFeed:
    """The replayer's bus: drops the vehicle's frames in ``SILENT``; after a send error it
    opens a fresh socket (the interface may have been replaced), at most twice a second."""

    def __init__(self, start: list[float]) -> None:
        self.start = start
        self.bus = can.Bus(interface="socketcan", channel=VCAN, ignore_config=True)
        self.failed_at: float | None = None
        self.dropped = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        t_rel = time.monotonic() - self.start[0]
        if SILENT[0] <= t_rel < SILENT[1]:
            self.dropped += 1
            return
        if self.failed_at is not None:
            if time.monotonic() - self.failed_at < 0.5:
                raise can.CanOperationError("feed: waiting to reopen")
            self.bus.shutdown()
            try:
                self.bus = can.Bus(interface="socketcan", channel=VCAN, ignore_config=True)
            except (can.CanError, OSError) as exc:
                self.failed_at = time.monotonic()
                raise can.CanOperationError(f"feed: {exc}") from exc
            self.failed_at = None
        try:
            self.bus.send(msg)
        except can.CanError:
            self.failed_at = time.monotonic()
            raise


class Candumps:
    """candump on our two frame ids, restarted after each link change (it exits on those)."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.paths: list[Path] = []
        self.proc: subprocess.Popen[bytes] | None = None
        self.restart()

    def restart(self) -> None:
        self.stop()
        path = self.out / f"candump-faults-{len(self.paths)}.log"
        self.paths.append(path)
        with path.open("w") as fh:
            self.proc = subprocess.Popen(["candump", "-L", f"{VCAN},5A0:7FF,5A1:7FF"], stdout=fh)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            self.proc.wait(timeout=10)


@dataclass
class FaultRun:
    status: list[tuple[float, int]]
    """(s from the replay start, STATE) of every STATUS frame candump saw."""
    onsets: list[tuple[float, int]]
    log: str
    code: int | None
    """The exit status; None: not stopped within ``STOP_WITHIN_S`` of SIGTERM (then killed)."""
    notified: list[str]
    """The datagrams on the notify socket after READY=1, read once the daemon had exited:
    this bench does not read it meanwhile, as a stalled service manager would not."""
    send_errors: int
    late_s: float
    """The replayer's largest lateness (real s): how far the VM fell behind."""
    gaps: list[tuple[float, float]]
    """Runs of frames the replayer skipped, too late to send (s from the replay start)."""


def _faults(start: list[float], dumps: Candumps, done: threading.Event) -> None:
    def at(t_rel: float) -> bool:
        return not done.wait(max(0.0, start[0] + t_rel - time.monotonic()))

    with can.Bus(interface="socketcan", channel=VCAN, ignore_config=True) as bus:
        for t_rel, frame in ((PASSIVE_AT_S, _error_frame(0x004, 0x10)),
                             (BUS_OFF_AT_S, _error_frame(0x040)),
                             (RESTART_AT_S, _error_frame(0x100))):
            if at(t_rel):
                bus.send(frame)
    if at(LINK_DOWN[0]):
        _ip("set", VCAN, "down")
    if at(LINK_DOWN[1]):
        _ip("set", VCAN, "up")
        dumps.restart()
    if at(UNPLUG[0]):
        _ip("delete", VCAN)
    if at(UNPLUG[1]):
        _ip("add", "dev", VCAN, "type", "vcan")
        _ip("set", VCAN, "up")
        dumps.restart()


@pytest.fixture(scope="module")
def faults(tmp_path_factory: pytest.TempPathFactory) -> FaultRun:
    tmp = tmp_path_factory.mktemp("faults")
    out = Path(os.environ.get("GPSGUARD_BENCH_OUT", tmp))
    drive = synthesize_drive(12, DRIVE_MIN)
    specs = plan_attacks(drive, [("small-bias", {"onset": ATTACK_ONSET_S})], seed=0)
    codec = FrameCodec()
    # made before the replay: in the emulated VM, encoding each frame as it is sent would
    # slow the replayer down by a fifth
    events = list(drive_events(drive, attacked_track(drive, specs, 10.0), codec))
    master, slave = os.openpty()
    tty.setraw(slave)
    config = tmp / "gpsguard.toml"
    # GPS_STALE_S: in an emulated VM on a busy host the daemon can fall seconds behind
    config.write_text(f'[can]\ninterface = "socketcan"\nchannel = "{VCAN}"\n'
                      f'[gps]\nport = "{os.ttyname(slave)}"\nstale_after_s = {GPS_STALE_S}\n'
                      f'[log]\ndir = "{tmp}/log"\n[state]\ndir = "{tmp}/state"\n')
    notify = tmp / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(notify))
    sock.settimeout(120.0)
    daemon_log = (out / "daemon-faults.log").open("w")
    daemon = subprocess.Popen([sys.executable, "-m", "gpsguard", "run", "--config", str(config)],
                              env=dict(os.environ, NOTIFY_SOCKET=str(notify)),
                              stderr=daemon_log)
    seen = b""
    while b"READY=1" not in seen:
        seen += sock.recv(4096)
    dumps = Candumps(out)
    start = [time.monotonic()]
    feed = FaultyFeed(start)
    done = threading.Event()
    injector = threading.Thread(target=_faults, args=(start, dumps, done), daemon=True)
    replayer = Replayer(cast(can.BusABC, feed), lambda data: os.write(master, data), SystemClock(),
                        max_late_s=MAX_LATE_S)
    start[0] = time.monotonic()
    injector.start()
    stats = replayer.run(iter(events), start[0], events[0].t_s)
    done.set()
    injector.join(timeout=30)
    time.sleep(2.0)
    daemon.send_signal(signal.SIGTERM)
    code: int | None = None
    try:
        code = daemon.wait(timeout=STOP_WITHIN_S)
    except subprocess.TimeoutExpired:
        daemon.kill()  # the first test fails and says what the daemon had sent systemd
        daemon.wait(timeout=STOP_WITHIN_S)
    notified = _datagrams(sock)
    sock.close()
    dumps.stop()
    daemon_log.close()
    os.close(master)
    os.close(slave)
    t0 = start[0] - time.monotonic() + time.time()  # candump stamps with the wall clock
    frames = Capture.read(*dumps.paths).frames
    status = [(t - t0, int(s["STATE"])) for t, s in
              Capture(frames).decoded(codec.status_id, codec) if s["crc_ok"]]
    alerts = Capture(frames).decoded(codec.alert_id, codec)
    onsets, active = [], False
    for t, s in alerts:
        if s["ACTIVE"] and not active:
            onsets.append((t - t0, int(s["ATTACK_TYPE"])))
        active = bool(s["ACTIVE"])
    run = FaultRun(status, onsets, (out / "daemon-faults.log").read_text(), code, notified,
                   stats.send_errors, stats.late_s, stats.gaps)
    (out / "faults-summary.json").write_text(json.dumps(
        {"status": status, "onsets": onsets, "code": code, "notified": notified,
         "send_errors": stats.send_errors,
         "late_s": stats.late_s, "frames": stats.frames, "epochs": stats.epochs,
         "feed_dropped": feed.dropped, "skipped_frames": stats.skipped_frames,
         "gaps": stats.gaps, "lateness": stats.lateness}, indent=1))
    return run


def _datagrams(sock: socket.socket) -> list[str]:
    """Every datagram queued on ``sock`` now."""
    sock.setblocking(False)
    out = []
    with contextlib.suppress(BlockingIOError):
        while True:
            out.append(sock.recv(4096).decode())
    return out


def _states(run: FaultRun, t_from: float, t_to: float) -> list[int]:
    """STATE of the STATUS frames in [t_from, t_to), but for those a replay gap may explain."""
    return [state for t, state in run.status if t_from <= t < t_to
            and not any(a <= t <= b + STALE_MARGIN_S for a, b in run.gaps)]


def test_the_daemon_survives_every_fault_and_exits_0(faults: FaultRun) -> None:
    assert faults.code == 0, (faults.notified, faults.log[-3000:])
    assert "Traceback" not in faults.log, faults.log[-3000:]


def test_silent_inputs_with_bus_off_show_can_stale_then_ok(faults: FaultRun) -> None:
    during = _states(faults, SILENT[0] + STALE_MARGIN_S, SILENT[1])
    assert during and all(s == DaemonState.CAN_STALE for s in during), (faults.late_s, faults.gaps,
                                                                        faults.status)
    after = _states(faults, SILENT[1] + STALE_MARGIN_S, LINK_DOWN[0])
    assert after and all(s == DaemonState.OK for s in after), (faults.late_s, faults.gaps,
                                                               faults.status)
    # each controller state logged once, in order
    lines = [line for line in faults.log.splitlines() if "CAN controller" in line]
    assert len(lines) == 3, lines
    assert "error-passive" in lines[0] and "bus-off" in lines[1] and "error-active" in lines[2]


def test_link_down_and_an_unplugged_interface_are_reopened_and_recover(faults: FaultRun) -> None:
    log = faults.log
    # one error per outage, whatever the daemon tried in between; the link going down keeps
    # its socket (it receives again once up), the unplugged interface needs a new one
    assert log.count("CAN receive failed") == 2, log[-3000:]
    assert log.count("CAN bus reopened") == 1, log[-3000:]
    # the unplugged interface failed to reopen for a while: said once, and python-can's own
    # ERROR line for each failed open stays out of the journal
    assert log.count("CAN bus could not be reopened") == 1, log[-3000:]
    assert "Could not access SocketCAN device" not in log, log[-3000:]
    # recovered when the frames are back, not at the frames queued before the link went down
    recovered_s = [float(x) for x in re.findall(r"CAN receive recovered after ([\d.]+) s", log)]
    assert len(recovered_s) == 2, log[-3000:]
    for outage, seconds in zip((LINK_DOWN, UNPLUG), recovered_s, strict=True):
        assert seconds >= outage[1] - outage[0] - 1.0, (outage, recovered_s)
    assert "state ok -> can_stale" in log, log[-3000:]  # STATUS cannot go out meanwhile
    # after the unplug the daemon's next attempt to open comes up to one backoff later
    for outage, margin_s, next_start in ((LINK_DOWN, STALE_MARGIN_S, UNPLUG[0]),
                                         (UNPLUG, BACKOFF_MAX_S + STALE_MARGIN_S, ATTACK_ONSET_S)):
        after = _states(faults, outage[1] + margin_s, next_start)
        assert after and all(s == DaemonState.OK for s in after), (outage, faults.late_s,
                                                                   faults.gaps, faults.status)


def test_no_false_alarm_through_the_faults_and_the_attack_after_them_is_detected(
        faults: FaultRun) -> None:
    assert len(faults.onsets) == 1, (faults.late_s, faults.gaps, faults.onsets)
    (onset,) = faults.onsets
    assert ATTACK_ONSET_S <= onset[0] <= ATTACK_ONSET_S + 20.0, (faults.late_s, faults.gaps,
                                                                  faults.onsets)
    # this drive's small-bias is typed stop by the core, offline and in-process alike
    assert AttackType(onset[1]) is not AttackType.NONE
