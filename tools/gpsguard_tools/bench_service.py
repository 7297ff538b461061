"""The daemon as its own process, and what its memory is made of.

``gpsguard run`` is started as systemd starts it (a process of its own, a config file,
``NOTIFY_SOCKET``) on a ``virtual`` bus and a pty. Nothing can feed it from outside over that
bus, so it is measured at rest after READY=1: everything imported, the model and the DBC
loaded, the buffers allocated. The baselines are interpreters that only import.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import tty
from pathlib import Path
from typing import Any

from gpsguard_tools.bench_proc import cpu_seconds, memory_mb

HEAVY = ("torch", "matplotlib")
RUNTIME_IMPORTS = ("import numpy, can, cantools, serial, pynmea2, can.interfaces.virtual; "
                   "import gpsguard.runtime.assemble, gpsguard.runtime.service, "
                   "gpsguard.commands.run")
# read inline: importing a helper would add its own imports to the figure
PRINT_HWM = "; print(open('/proc/self/status').read().split('VmHWM:')[1].split()[0])"


def import_baselines() -> dict[str, float]:
    """Peak RSS (MiB) of a bare interpreter, with numpy, and with what the daemon imports."""
    out = {}
    for name, code in (("interpreter_mb", "pass"), ("numpy_mb", "import numpy"),
                       ("runtime_imports_mb", RUNTIME_IMPORTS)):
        done = subprocess.run([sys.executable, "-c", code + PRINT_HWM], capture_output=True,
                              text=True, check=True)
        out[name] = int(done.stdout.strip()) / 1024.0
    return out


def idle_service(idle_s: float = 10.0) -> dict[str, Any]:
    """``gpsguard run`` in a process of its own, ready but without input: RSS and idle CPU."""
    from gpsguard_tools.demo import demo_config_text

    with tempfile.TemporaryDirectory(prefix="gpsguard-bench-run-") as tmp:
        work = Path(tmp)
        master, slave = os.openpty()
        tty.setraw(slave)
        config = work / "gpsguard.toml"
        config.write_text(demo_config_text(work, f"bench-{os.getpid()}", os.ttyname(slave)))
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        sock.bind(str(work / "notify.sock"))
        sock.settimeout(60.0)
        env = dict(os.environ, NOTIFY_SOCKET=str(work / "notify.sock"))
        proc = subprocess.Popen([sys.executable, "-m", "gpsguard", "run", "--config", str(config)],
                                env=env, stderr=subprocess.DEVNULL)
        try:
            while b"READY=1" not in sock.recv(4096):
                pass
            maps = Path(f"/proc/{proc.pid}/maps").read_text()
            cpu0, t0 = cpu_seconds(proc.pid), time.monotonic()
            time.sleep(idle_s)  # the measured interval itself
            cpu1, t1 = cpu_seconds(proc.pid), time.monotonic()
            rss = memory_mb(proc.pid)
            proc.send_signal(signal.SIGTERM)
            code = proc.wait(timeout=10.0)
        finally:
            proc.kill()
            sock.close()
            os.close(master)
            os.close(slave)
    return {"rss_mb": rss["VmRSS"], "peak_rss_mb": rss["VmHWM"],
            "idle_cpu_percent": 100.0 * (cpu1 - cpu0) / (t1 - t0), "idle_s": t1 - t0,
            "exit_code": code,
            "heavy_libraries_mapped": sorted({h for h in HEAVY if f"/{h}/" in maps})}
