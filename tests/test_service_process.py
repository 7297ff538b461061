"""``gpsguard run`` as the service manager sees it: a real process, a real config file."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

EX_CONFIG = 78

GOOD = """
[can]
interface = "virtual"
channel = "{channel}"
[gps]
port = "{port}"
[log]
dir = "{tmp}/log"
[state]
dir = "{tmp}/state"
"""


def write_config(tmp_path: Path, pty: str, extra: str = "", replace: tuple[str, str] = ("", "")) -> Path:
    text = GOOD.format(channel=f"svc-{os.getpid()}", port=pty, tmp=tmp_path) + extra
    text = text.replace(*replace) if replace[0] else text
    path = tmp_path / "gpsguard.toml"
    path.write_text(text)
    return path


def wait_for(sock: socket.socket, state: str) -> list[str]:
    seen: list[str] = []
    while state not in seen:
        seen.extend(sock.recv(4096).decode().split("\n"))
    return seen


def test_ready_then_sigterm_exits_0_within_2_s(tmp_path: Path, pty_path: str,
                                               notify_socket: tuple[socket.socket, str]) -> None:
    sock, sock_path = notify_socket
    config = write_config(tmp_path, pty_path)
    env = dict(os.environ, NOTIFY_SOCKET=sock_path, WATCHDOG_USEC="2000000")
    proc = subprocess.Popen([sys.executable, "-m", "gpsguard", "run", "--config", str(config)],
                            env=env, stderr=subprocess.PIPE, text=True)
    try:
        assert "READY=1" in wait_for(sock, "READY=1")
        assert "WATCHDOG=1" in wait_for(sock, "WATCHDOG=1")  # the main loop pings
        start = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=5.0)
        elapsed = time.monotonic() - start
    finally:
        proc.kill()
    assert code == 0, proc.stderr.read() if proc.stderr else ""
    assert elapsed < 2.0
    assert "STOPPING=1" in wait_for(sock, "STOPPING=1")


def test_without_the_gps_device_the_service_starts_and_keeps_trying(
        tmp_path: Path, notify_socket: tuple[socket.socket, str]) -> None:
    sock, sock_path = notify_socket
    config = write_config(tmp_path, str(tmp_path / "gps0"))  # not plugged in (yet)
    env = dict(os.environ, NOTIFY_SOCKET=sock_path, WATCHDOG_USEC="2000000")
    proc = subprocess.Popen([sys.executable, "-m", "gpsguard", "run", "--config", str(config)],
                            env=env, stderr=subprocess.PIPE, text=True)
    try:
        assert "READY=1" in wait_for(sock, "READY=1")
        for _ in range(3):  # ~3 s: the reopen attempts at 0.5, 1.5 and 3.5 s
            assert "WATCHDOG=1" in wait_for(sock, "WATCHDOG=1")
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=10.0)
    finally:
        proc.kill()
    stderr = proc.stderr.read() if proc.stderr else ""
    assert code == 0, stderr
    assert stderr.count(f"GPS {tmp_path / 'gps0'} unavailable") == 1, stderr


def statuses(sock: socket.socket, until: str, then_watchdogs: int) -> list[str]:
    """Every ``STATUS=`` sent until ``until`` and ``then_watchdogs`` WATCHDOG=1 pings after it."""
    seen: list[str] = []
    pings: int | None = None
    while pings is None or pings < then_watchdogs:
        for line in sock.recv(4096).decode().split("\n"):
            if line.startswith("STATUS="):
                seen.append(line.removeprefix("STATUS="))
                pings = 0 if seen[-1] == until else pings
            elif line == "WATCHDOG=1" and pings is not None:
                pings += 1
    return seen


def test_systemd_is_told_the_state_at_ready_and_on_each_change_only(
        tmp_path: Path, pty_path: str, notify_socket: tuple[socket.socket, str]) -> None:
    sock, sock_path = notify_socket
    config = write_config(tmp_path, pty_path)  # the receiver sends nothing: no fix
    env = dict(os.environ, NOTIFY_SOCKET=sock_path, WATCHDOG_USEC="2000000")
    proc = subprocess.Popen([sys.executable, "-m", "gpsguard", "run", "--config", str(config)],
                            env=env, stderr=subprocess.PIPE, text=True)
    try:
        ready = sock.recv(4096).decode().split("\n")
        assert ready[:2] == ["READY=1", "STATUS=starting"], ready
        # no fix for gps.stale_after_s: unavailable, said once over the next 3 s of pings
        assert statuses(sock, "gps_unavailable", 3) == ["gps_unavailable"]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10.0) == 0
    finally:
        proc.kill()


HARNESS = """
import os, signal, socket, sys, threading
sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
sock.bind(sys.argv[2]); sock.settimeout(60)
os.environ["NOTIFY_SOCKET"] = sys.argv[2]

def check():
    while b"READY=1" not in sock.recv(4096):
        pass
    heavy = sorted(m for m in sys.modules
                   if m.split(".")[0] in ("torch", "matplotlib", "gpsguard_tools"))
    print("HEAVY", heavy, flush=True)
    os.kill(os.getpid(), signal.SIGTERM)

threading.Thread(target=check, daemon=True).start()
from gpsguard.cli import main
sys.exit(main(["run", "--config", sys.argv[1]]))
"""


def test_import_and_run_never_load_torch_or_matplotlib(tmp_path: Path, pty_path: str) -> None:
    config = write_config(tmp_path, pty_path)
    plain = subprocess.run([sys.executable, "-c", "import gpsguard, gpsguard.cli, sys; "
                            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
                            "('torch', 'matplotlib')))"], capture_output=True, text=True, check=True)
    assert plain.stdout.strip() == "[]"
    running = subprocess.run([sys.executable, "-c", HARNESS, str(config), str(tmp_path / "n.sock")],
                             capture_output=True, text=True, timeout=120)
    assert "HEAVY []" in running.stdout, running.stdout + running.stderr


BAD_CONFIGS = [
    ("missing key", ("channel = ", "# channel = "), "", "can.channel"),
    ("wrong type", ("", ""), "\n[output]\nalert_rate_hz = \"fast\"\n", "output.alert_rate_hz"),
    ("unknown key", ("", ""), "\n[detector]\nmodle = \"x.npz\"\n", "detector.modle"),
    ("unknown DBC signal", ("", ""), "\n[can.speed]\nsignal = \"NOPE\"\n", "can.speed.signal"),
    ("unreadable model", ("", ""), "\n[detector]\nmodel = \"missing.npz\"\n", "detector.model"),
    ("malformed TOML", ("", ""), "\n[gps\n", "line"),
    ("gpsd and a serial port", ("[gps]\n", '[gps]\nsource = "gpsd://127.0.0.1:2947"\n'), "",
     "gps.source"),
]


@pytest.mark.parametrize(("kind", "replace", "extra", "named"), BAD_CONFIGS,
                         ids=[c[0] for c in BAD_CONFIGS])
def test_each_kind_of_bad_config_exits_78_naming_the_key(tmp_path: Path, pty_path: str, kind: str,
                                                         replace: tuple[str, str], extra: str,
                                                         named: str) -> None:
    config = write_config(tmp_path, pty_path, extra, replace)
    done = subprocess.run([sys.executable, "-m", "gpsguard", "run", "--config", str(config)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == EX_CONFIG, (kind, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr  # one clear message
    assert str(config) in lines[0] and named in lines[0], lines[0]


def test_a_restart_keeps_what_the_adaptive_detector_learnt(tmp_path: Path, pty_path: str,
                                                         notify_socket: tuple[socket.socket, str]) -> None:
    from gpsguard.artifacts import bundled_path, load_model
    from gpsguard.faultlog import file_identity
    from gpsguard.runtime.state import AdaptiveState, StateStore

    sock, sock_path = notify_socket
    # a configured profile: its state is restored at start (auto: once it is chosen)
    config = write_config(tmp_path, pty_path, '\n[detector]\nprofile = "hdd-like"\n')
    identity = {"model_identity": load_model(bundled_path("model.npz")).identity,
                "calibration_sha256": file_identity(bundled_path("calibration.json"))["sha256"],
                "mode": "gpsguard"}
    store = StateStore(tmp_path / "state", identity)
    store.save(AdaptiveState(234_567, 0.0512, 0.0277))  # what an earlier run had learnt
    env = dict(os.environ, NOTIFY_SOCKET=sock_path)
    proc = subprocess.Popen([sys.executable, "-m", "gpsguard", "run", "--config", str(config)],
                            env=env, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(sock, "READY=1")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5.0) == 0
    finally:
        proc.kill()
    stderr = proc.stderr.read() if proc.stderr else ""
    assert "adaptive state restored: n 234567" in stderr
    # saved again at shutdown, from the restored state — not from the calibration's n0
    assert store.load() == AdaptiveState(234_567, 0.0512, 0.0277)
