"""gpsguard bench: every part runs and reports its figures (no assertions on absolute times)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import pytest

from gpsguard.nmea import NmeaReader
from gpsguard.runtime.service import Daemon
from gpsguard_tools import bench_daemon, bench_service
from gpsguard_tools.bench import HEADLINE_KEYS
from gpsguard_tools.commands import bench
from gpsguard_tools.replay import nmea_epoch


def test_quick_core_and_evaluate_write_every_headline_key(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("torch")
    out = tmp_path / "bench.json"
    args = argparse.Namespace(json=False, json_out=out, details_out=tmp_path / "details.json",
                              quick=True, only=("core", "evaluate"))
    assert bench.run(args) == 0
    figures = json.loads(out.read_text())
    assert set(figures) == {*HEADLINE_KEYS, "machine"}
    assert isinstance(figures["machine"], str) and "cores" in figures["machine"]
    measured = ("core_x_realtime", "core_vs_torch_ratio", "evaluate_seconds")
    for key in HEADLINE_KEYS:
        value = figures[key]
        if key in measured:
            assert isinstance(value, float) and math.isfinite(value) and value > 0, key
        else:
            assert value is None, key
    details = json.loads((tmp_path / "details.json").read_text())
    # the torch loop ran the same model: its predictions agree to float32 rounding
    assert details["core"]["torch_max_difference_m"] < 1e-4
    assert details["evaluate"]["epochs"] > 0
    assert "core_x_realtime" in capsys.readouterr().out


def test_an_unknown_part_is_named_in_the_error() -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="unknown part.*'?lateny"):
        bench._parts("core,lateny")
    assert bench._parts("latency, daemon") == ("latency", "daemon")


def test_a_written_epoch_and_the_parsed_epoch_share_a_key() -> None:
    # latency joins the replayer's write stamp to the daemon's stamps by this key
    t = 1491846065.0 + 12 * 3600 + 34 * 60 + 56.7
    data = nmea_epoch(t, 37.39, -122.05, 10.0, 90.0)
    reader = NmeaReader()
    epochs = reader.feed(data, 0.0) + reader.flush(10.0)
    assert [bench_daemon._key(e.utc_time_s) for e in epochs] == [bench_daemon._nmea_key(data)]


def test_the_daemon_is_instrumented_only_inside_the_block() -> None:
    original = Daemon._on_verdict
    with bench_daemon._instrumented(bench_daemon._Probe()):
        assert Daemon._on_verdict is not original
    assert Daemon._on_verdict is original


@pytest.mark.slow
def test_latency_steady_state_and_heap_run_on_short_replays() -> None:
    latency = bench_daemon.latency(0.25)
    assert latency["verdicts"] >= 50
    assert latency["write_to_verdict"]["p50_ms"] > 0
    assert latency["gps_period_ms"] == pytest.approx(100.0, abs=1.0)
    steady = bench_daemon.steady_state(3.0)
    assert steady["daemon_cpu_percent"] > 0
    assert steady["heavy_modules"] == []
    assert len(steady["daemon_thread_cpu_percent"]) == 3
    heap = bench_daemon.heap_growth(3.0, settle_s=5.0)
    assert heap["daemon_heap_kib_at_start"] > 0 and heap["largest_growth"]
    service = bench_service.idle_service(idle_s=1.0)
    assert service["exit_code"] == 0 and service["heavy_libraries_mapped"] == []
