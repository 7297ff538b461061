"""Daemon latency on real SocketCAN: the latency benchmark's harness (``gpsguard bench``,
part ``latency``) replayed over vcan0 instead of a python-can virtual bus.

Inside the bench VM this is software emulation, so its figures are labelled *emulated*
(docs/benchmarks.md, section 3); they are written to ``$GPSGUARD_BENCH_OUT/latency-vcan.json``
and printed. Nothing here asserts a time: the test checks that the run measured what it
says it measured (≥ 1,000 epochs at 10 Hz, every one judged).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

VCAN = "vcan0"
MINUTES = 2.0
"""1,200 epochs at 10 Hz; the first 5 s and the last epoch are left out of the figures."""

pytestmark = pytest.mark.skipif(not Path(f"/sys/class/net/{VCAN}").exists(),
                                reason=f"no {VCAN} (run scripts/vcan-bench)")


def test_latency_over_vcan_is_measured_for_every_epoch() -> None:
    out = Path(os.environ.get("GPSGUARD_BENCH_OUT", "."))
    done = subprocess.run([sys.executable, "-m", "gpsguard_tools.bench_daemon", "latency",
                           str(MINUTES), "7", "--socketcan", VCAN],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    (out / "latency-vcan.json").write_text(json.dumps(result, indent=1))
    total = result["write_to_verdict"]
    print(f"\nlatency over {result['can_bus']} (emulated): {result['verdicts']} epochs, NMEA "
          f"written → verdict p50 {total['p50_ms']:.2f} / p99 {total['p99_ms']:.2f} / max "
          f"{total['max_ms']:.2f} ms; bus send → received p50 {result['bus']['p50_ms']:.2f} ms")
    assert result["can_bus"] == f"socketcan {VCAN}"
    assert result["gps_period_ms"] == pytest.approx(100.0, abs=1.0)
    assert result["verdicts"] >= 1000
    assert all(math.isfinite(total[k]) and total[k] > 0 for k in ("p50_ms", "p99_ms", "max_ms"))
