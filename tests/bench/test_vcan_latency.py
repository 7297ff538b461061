"""Daemon latency on real SocketCAN: the latency benchmark's harness (``gpsguard bench``,
part ``latency``) replayed over vcan0 instead of a python-can virtual bus.

Inside the bench VM this is software emulation, so its figures are labelled *emulated*
(docs/benchmarks.md, section 3); they are written to ``$GPSGUARD_BENCH_OUT/latency-vcan.json``
and printed. Nothing here asserts a time: the test checks that the run measured what it
says it measured — over vcan0, the GPS written at 10 Hz or, where the emulated VM cannot keep
up, slower (never faster), enough judged epochs for a p99 — and the JSON records the rate
the replay kept (``gps_period_ms``, ``replay_late_ms``). On the 2026-12-14 machine the VM kept
10 Hz (1,154 epochs); on the 2026-12-17 one, 1.4 × slower per thread, it fell to 140 ms a
fix (754 epochs judged in the replay's 2 minutes; docs/benchmarks.md, section 3).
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
MIN_EPOCHS = 600
"""Judged epochs needed for the figures: six or more beyond the p99."""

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
    assert result["gps_period_ms"] >= 99.0  # the receiver's 10 Hz, or slower when the VM lags
    assert result["verdicts"] >= MIN_EPOCHS
    assert all(math.isfinite(total[k]) and total[k] > 0 for k in ("p50_ms", "p99_ms", "max_ms"))
