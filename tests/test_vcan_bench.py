"""The real-SocketCAN bench (tests/bench) as part of the suite: on this kernel's vcan0, or in
a VM where the kernel has no CAN. In CI it must run and pass; elsewhere it skips with one
line naming what is missing."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
MISSING = 3


@pytest.mark.slow
def test_the_vcan_bench_passes(tmp_path: Path) -> None:
    done = subprocess.run([str(REPO / "scripts" / "vcan-bench"), str(tmp_path)],
                          capture_output=True, text=True, timeout=1800)
    if done.returncode == MISSING:
        reason = done.stderr.strip().splitlines()[-1]
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI must run the vcan bench: {reason}")
        pytest.skip(reason)
    assert done.returncode == 0, (done.stdout + done.stderr)[-6000:]
    # test_vcan.py (4), test_can_faults.py (4), test_vcan_latency.py (1) and
    # test_candump_peer.py (1), in one VM boot
    assert "10 passed" in done.stdout, done.stdout[-3000:]
    latency = tmp_path / "latency-vcan.json"
    assert latency.exists()
    print(latency.read_text())
