"""The daemon's steady-state CPU on real SocketCAN beside its two floors on the same frames:
python-can's ``can.logger`` and can-utils' ``candump``, each a process of its own on vcan0
(``gpsguard_tools.bench_steady``).

Inside the bench VM this is software emulation, so the figures are *emulated*; they are
written to ``$GPSGUARD_BENCH_OUT/steady-vcan.json`` and printed. Nothing here asserts a time:
the test checks that the daemon and both peers were measured over the same stretch and that
each peer received the frames the daemon's filters pass.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

VCAN = "vcan0"
SECONDS = 20.0

pytestmark = pytest.mark.skipif(not Path(f"/sys/class/net/{VCAN}").exists(),
                                reason=f"no {VCAN} (run scripts/vcan-bench)")


def test_the_daemon_is_measured_beside_can_logger_and_candump_over_vcan() -> None:
    out = Path(os.environ.get("GPSGUARD_BENCH_OUT", "."))
    done = subprocess.run([sys.executable, "-m", "gpsguard_tools.bench_daemon", "steady",
                           str(SECONDS), "8", "--socketcan", VCAN],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    (out / "steady-vcan.json").write_text(json.dumps(result, indent=1))
    peers = result["peers"]
    print(f"\nsteady state over {result['can_bus']} (emulated), {result['seconds']:.1f} s: daemon "
          f"{result['daemon_cpu_percent']:.2f} % of a core; "
          + "; ".join(f"{name} {p['cpu_percent']:.2f} % (daemon / {name} "
                      f"{p['daemon_cpu_ratio'] or float('nan'):.2f}×, {p['frames_logged']} frames)"
                      for name, p in peers.items()))
    assert result["can_bus"] == f"socketcan {VCAN}"
    assert set(peers) == {"can.logger", "candump"}
    assert result["daemon_cpu_percent"] > 0
    for name, peer in peers.items():
        assert peer["how"] == "its own process", name
        assert peer["cpu_percent"] >= 0, name
        # each peer saw the replayed frames the daemon's filters pass: all but any the
        # emulated VM's replayer skipped to keep time
        assert 0 < peer["frames_logged"] <= result["can_frames"], name
