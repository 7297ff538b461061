"""What the daemon leaves on disk and what it runs: modes 0640/0750, no shell-outs, no listeners."""

from __future__ import annotations

import ast
import os
import signal
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from gpsguard.faultlog import FaultLog, FreezeFrame
from gpsguard.runtime.state import AdaptiveState, StateStore

PACKAGE = Path(__file__).resolve().parent.parent / "daemon" / "gpsguard"
IDENTITY = {"model_identity": "m", "calibration_sha256": "c", "mode": "gpsguard"}


def modes(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): stat.S_IMODE(p.stat().st_mode) for p in root.rglob("*")}


@pytest.mark.parametrize("umask", [0o000, 0o022, 0o077])
def test_log_and_state_files_are_0640_in_0750_folders_whatever_the_umask(tmp_path: Path,
                                                                         umask: int) -> None:
    old = os.umask(umask)
    try:
        log = FaultLog(tmp_path / "log" / "nested", 400, 2)  # two folders to create
        for i in range(6):  # enough to rotate twice
            log.write({"kind": "sample", "event_id": "e", "seq": i, "pad": "x" * 100})
        freeze = FreezeFrame(tmp_path / "log" / "nested", 1.0)
        freeze.add_nmea("$GPGGA,x*00\r\n", 0.5)
        freeze.trigger("e", 1.0)
        assert freeze.poll(5.0) == ["e"]
        assert StateStore(tmp_path / "state" / "deep", IDENTITY).save(AdaptiveState(5, 0.1, 0.1))
    finally:
        os.umask(old)
    found = modes(tmp_path)
    folders = {k: v for k, v in found.items() if (tmp_path / k).is_dir()}
    files = {k: v for k, v in found.items() if not (tmp_path / k).is_dir()}
    assert {"log/nested/faults.jsonl.2", "log/nested/freeze/e.nmea",
            "state/deep/adaptive_state.json"} <= set(files)
    assert set(files.values()) == {0o640}, files
    assert set(folders.values()) == {0o750}, folders


def test_a_folder_that_exists_keeps_the_mode_its_owner_gave_it(tmp_path: Path) -> None:
    tmp_path.joinpath("log").mkdir(mode=0o700)
    FaultLog(tmp_path / "log", 10_000, 1).write({"kind": "onset"})
    assert stat.S_IMODE((tmp_path / "log").stat().st_mode) == 0o700


FORBIDDEN_MODULES = {"subprocess", "pty", "socketserver", "http.server", "xmlrpc.server",
                     "multiprocessing", "asyncio.subprocess"}
FORBIDDEN_CALLS = {"system", "popen", "execv", "execve", "execvp", "execvpe", "execl", "execle",
                   "execlp", "execlpe", "spawnv", "spawnve", "spawnvp", "spawnvpe", "spawnl",
                   "spawnle", "spawnlp", "spawnlpe", "posix_spawn", "posix_spawnp", "fork",
                   "forkpty", "bind", "listen", "create_server", "start_server", "create_subprocess_exec",
                   "create_subprocess_shell"}


def shell_outs(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names] + [
                f"call:{a.name}" for a in node.names if a.name in FORBIDDEN_CALLS]
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            names = [f"call:{name}"] if name in FORBIDDEN_CALLS else []
        else:
            continue
        found += [f"{path.relative_to(PACKAGE)}:{node.lineno}: {n}" for n in names
                  if n in FORBIDDEN_MODULES or n.startswith("call:")]
    return found


def test_the_runtime_never_shells_out_forks_or_listens() -> None:
    sources = sorted(PACKAGE.rglob("*.py"))
    assert len(sources) > 20
    found = [hit for path in sources for hit in shell_outs(path)]
    assert found == []


def test_the_scan_finds_what_it_looks_for(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", tmp_path)
    bad = tmp_path / "bad.py"
    bad.write_text("import subprocess\nfrom os import popen\nimport os\nos.system('ls')\n"
                   "s.listen(1)\n")
    assert [h.split(": ")[1] for h in shell_outs(bad)] == [
        "subprocess", "call:popen", "call:system", "call:listen"]


# ---- a running daemon's open sockets ---------------------------------------------------------

def socket_inodes(pid: int) -> set[str]:
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:["):-1])
    return inodes


def listening(pid: int, inodes: set[str]) -> list[str]:
    """The process's sockets that could accept anything: IP ones of any kind, listening
    or bound Unix ones (the notify socket is a short-lived unbound datagram sender)."""
    found = []
    net = Path(f"/proc/{pid}/net")
    for table in ("tcp", "tcp6", "udp", "udp6", "raw", "raw6", "udplite", "udplite6"):
        path = net / table
        for line in path.read_text().splitlines()[1:] if path.exists() else []:
            fields = line.split()
            if fields[9] in inodes:
                found.append(f"{table}: {line.strip()}")
    for line in (net / "unix").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[6] in inodes and (int(fields[3], 16) & 0x10000 or len(fields) > 7):
            found.append(f"unix: {line.strip()}")  # __SO_ACCEPTCON, or bound to a path
    return found


def test_a_running_daemon_has_no_listening_or_network_socket(tmp_path: Path, pty_path: str) -> None:
    notify_path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(notify_path)
    sock.settimeout(60.0)
    config = tmp_path / "gpsguard.toml"
    config.write_text(f'[can]\ninterface = "virtual"\nchannel = "fp-{os.getpid()}"\n'
                      f'[gps]\nport = "{pty_path}"\n[log]\ndir = "{tmp_path}/log"\n'
                      f'[state]\ndir = "{tmp_path}/state"\n'
                      # a named profile saves its state at shutdown (auto: once it has chosen)
                      '[detector]\nprofile = "hdd-like"\n')
    proc = subprocess.Popen([sys.executable, "-m", "gpsguard", "run", "--config", str(config)],
                            env=dict(os.environ, NOTIFY_SOCKET=notify_path), umask=0o000,
                            stderr=subprocess.PIPE, text=True)
    try:
        while b"READY=1" not in sock.recv(4096):
            pass
        inodes = socket_inodes(proc.pid)
        found = listening(proc.pid, inodes)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10.0) == 0
    finally:
        proc.kill()
        sock.close()
    assert found == [], found
    # the state saved at shutdown, under umask 000: still 0750 / 0640
    assert stat.S_IMODE((tmp_path / "state").stat().st_mode) == 0o750
    assert stat.S_IMODE((tmp_path / "state" / "adaptive_state.json").stat().st_mode) == 0o640


def test_the_socket_check_sees_a_listener(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as tcp, \
            socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as unix:
        tcp.bind(("127.0.0.1", 0))
        tcp.listen(1)
        unix.bind(str(tmp_path / "l.sock"))
        unix.listen(1)
        found = listening(os.getpid(), socket_inodes(os.getpid()))
    assert [f.split(":")[0] for f in found] == ["tcp", "unix"], found
