"""The daemon and a notify socket nobody reads: systemd's notify protocol must never hold it up.

A unix datagram socket queues a few datagrams (``net.unix.max_dgram_qlen``, 10 where systemd
has not raised it, as in the vcan bench VM); a sender that waits for room waits for ever
if nobody reads. The CAN fault bench reads its socket only until READY=1: a run with a few
more STATUS changes than usual filled it, and ``gpsguard run`` then hung in STOPPING=1
after SIGTERM.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

from gpsguard.runtime.notify import SystemdNotifier

CONFIG = """
[can]
interface = "virtual"
channel = "notify-{pid}"
[gps]
port = "{port}"
[log]
dir = "{tmp}/log"
[state]
dir = "{tmp}/state"
"""
STOP_WITHIN_S = 5.0
SEND_WITHIN_S = 2.0


def fill(path: str) -> int:
    """Queue datagrams on the socket at ``path`` until its queue is full; how many it took."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sender:
        for queued in range(100_000):
            try:
                sender.sendto(b"X-FILLER=1", socket.MSG_DONTWAIT, path)
            except BlockingIOError:
                return queued
    raise AssertionError("the notify socket never filled")


def drain(sock: socket.socket) -> list[str]:
    """Every datagram queued on ``sock`` now."""
    out = []
    timeout_s = sock.gettimeout()
    sock.setblocking(False)
    try:
        while True:
            out.append(sock.recv(4096).decode())
    except BlockingIOError:
        return out
    finally:
        sock.settimeout(timeout_s)


def test_sigterm_stops_the_daemon_while_nobody_reads_its_full_notify_socket(
        tmp_path: Path, pty_path: str, notify_socket: tuple[socket.socket, str]) -> None:
    sock, sock_path = notify_socket
    config = tmp_path / "gpsguard.toml"
    config.write_text(CONFIG.format(pid=os.getpid(), port=pty_path, tmp=tmp_path))
    stderr_path = tmp_path / "daemon.log"
    with stderr_path.open("w") as stderr:
        proc = subprocess.Popen([sys.executable, "-m", "gpsguard", "run", "--config", str(config)],
                                env=dict(os.environ, NOTIFY_SOCKET=sock_path), stderr=stderr)
    try:
        while "READY=1" not in sock.recv(4096).decode():
            pass
        assert fill(sock_path) > 0
        proc.send_signal(signal.SIGTERM)
        try:
            code: int | None = proc.wait(timeout=STOP_WITHIN_S)
        except subprocess.TimeoutExpired:
            code = None
    finally:
        drain(sock)  # a daemon blocked in a send can go on now, and is killed anyway
        proc.kill()
        proc.wait(timeout=10.0)
    log = stderr_path.read_text()
    assert code == 0, f"not stopped within {STOP_WITHIN_S} s of SIGTERM: {log[-2000:]}"
    assert log.count("notify socket") == 1 and "is not read" in log, log


def test_datagrams_a_full_socket_cannot_take_are_counted_and_the_status_is_sent_again(
        notify_socket: tuple[socket.socket, str]) -> None:
    sock, path = notify_socket
    notifier = SystemdNotifier(path)
    assert fill(path) > 0
    sent = threading.Event()

    def send() -> None:
        notifier.status("starting", ready=True)
        notifier.status("starting")
        notifier.status("ok")
        notifier.notify("WATCHDOG=1")
        sent.set()

    threading.Thread(target=send, daemon=True).start()
    try:
        assert sent.wait(SEND_WITHIN_S), "a send waited for room on the full socket"
    finally:
        drain(sock)  # lets a sender that waits go on
    notifier.status("ok")  # READY=1 was never delivered: it goes with this status
    notifier.status("ok")
    notifier.notify("WATCHDOG=1")
    assert drain(sock) == ["READY=1\nSTATUS=ok", "WATCHDOG=1"]
    notifier.status("gps_unavailable")
    assert drain(sock) == ["STATUS=gps_unavailable"]
    assert notifier.dropped == 4
