"""The daemon carries the receiver's position grid into its error model from its first fixes
(issue 18, item 2), and builds the same error model as the offline tools do from the session;
the log and STATUS say so."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from test_quantum_error_model import QUANTUM_DEG, SEED, phone_monitors

from gpsguard.artifacts import bundled_artifacts, load_calibration, load_model
from gpsguard.config import load_config
from gpsguard.runtime.assemble import build_daemon
from gpsguard.runtime.clock import SystemClock
from gpsguard.runtime.service import Daemon
from gpsguard_tools.auto_profile_bench import drive_nmea
from gpsguard_tools.demo import demo_config_text
from gpsguard_tools.drive import Drive
from gpsguard_tools.synth import as_logged, synthesize_drive


@pytest.fixture
def auto_daemon(tmp_path: Path) -> Iterator[Daemon]:
    (tmp_path / "gpsguard.toml").write_text(demo_config_text(tmp_path, "test-quantum", "/dev/null"))
    bus = can.Bus(interface="virtual", channel="test-quantum", receive_own_messages=False)
    yield build_daemon(load_config(tmp_path / "gpsguard.toml"), bus, SystemClock())
    bus.shutdown()


def _feed(daemon: Daemon, drive: Drive, seconds: float) -> None:
    daemon._on_nmea(drive_nmea(drive, 1.0, quality=1, seconds=seconds), daemon.clock.monotonic())


def test_the_daemon_builds_from_its_first_fixes_the_error_model_evaluate_builds(
        auto_daemon: Daemon, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="gpsguard")
    drive = as_logged(synthesize_drive(SEED, 1.0, "phone"), None, QUANTUM_DEG)
    _feed(auto_daemon, drive, 60.0)
    watch, profile = auto_daemon.quantum, auto_daemon.profile
    assert watch is not None and watch.quantum is not None
    assert profile is not None and profile.choice is not None
    assert profile.choice.profile == "phone"
    # offline: evaluate's monitor for the whole session, on the same bundled files
    _, offline = phone_monitors()
    daemon_monitor = auto_daemon.pipeline.monitor
    assert daemon_monitor is profile.parts["phone"].monitor
    assert daemon_monitor.consistency is not None and offline.consistency is not None
    daemon_model = daemon_monitor.consistency.calibration.model
    offline_model = offline.consistency.calibration.model
    assert daemon_model.gps_noise_m == pytest.approx(offline_model.gps_noise_m, rel=1e-6)
    assert daemon_model == dataclasses.replace(offline_model, gps_noise_m=daemon_model.gps_noise_m)
    # the metres east of 1e-4° are taken at the first fixes' latitude and at the session's:
    # within a part in 10⁵ over a drive of a few km
    for key in ("displacement_threshold_m", "speed_threshold_mps", "sigma0_m",
                "reference_noise_m"):
        assert getattr(daemon_monitor.detector.calibration, key) == pytest.approx(
            getattr(offline.detector.calibration, key), rel=1e-5)
    said = [r.getMessage() for r in caplog.records if "position grid" in r.getMessage()]
    assert len(said) == 1 and "positions in steps of 1e-4°" in said[0]
    assert "in the error model: σ = q/√12 = 3.2" in said[0]
    auto_daemon._status()
    assert auto_daemon.notifier.status_text is not None
    assert auto_daemon.notifier.status_text.endswith(
        "profile phone (auto); positions in 1e-4° steps, in the error model")


def test_the_daemon_on_an_unquantized_receiver_keeps_its_detector(auto_daemon: Daemon) -> None:
    _feed(auto_daemon, synthesize_drive(SEED, 1.0, "phone"), 60.0)
    assert auto_daemon.quantum is not None and auto_daemon.quantum.told
    assert auto_daemon.quantum.quantum is None
    profile = auto_daemon.profile
    assert profile is not None and profile.choice is not None
    monitor = auto_daemon.pipeline.monitor
    model_path, calibration_path = bundled_artifacts("phone")
    assert monitor.detector.calibration == load_calibration(calibration_path,
                                                            load_model(model_path))


def test_while_the_grid_cannot_be_told_the_quantized_fixes_are_held_and_status_says_so(
        auto_daemon: Daemon) -> None:
    drive = as_logged(synthesize_drive(SEED, 1.0, "phone"), None, QUANTUM_DEG)
    _feed(auto_daemon, drive, 12.0)  # standing at the start: a handful of grid points
    watch = auto_daemon.quantum
    assert watch is not None and not watch.told and watch.holding
    assert auto_daemon.pipeline.placer.counts.placed == 0  # none placed to be judged
    auto_daemon._status()
    assert auto_daemon.notifier.status_text is not None
    assert auto_daemon.notifier.status_text.startswith("starting: profile phone (auto); "
                                                       "telling the position grid (")


def test_a_full_precision_receiver_is_never_held(auto_daemon: Daemon) -> None:
    _feed(auto_daemon, synthesize_drive(SEED, 1.0, "phone"), 12.0)
    watch = auto_daemon.quantum
    assert watch is not None and watch.held_epochs == 0
    assert auto_daemon.pipeline.placer.counts.placed > 0


def test_a_configured_profile_carries_the_grid_too(tmp_path: Path) -> None:
    (tmp_path / "gpsguard.toml").write_text(
        demo_config_text(tmp_path, "test-quantum-fixed", "/dev/null")
        + '\n[detector]\nprofile = "phone"\n')
    bus = can.Bus(interface="virtual", channel="test-quantum-fixed", receive_own_messages=False)
    try:
        daemon = build_daemon(load_config(tmp_path / "gpsguard.toml"), bus, SystemClock())
        assert daemon.profile is None
        before = daemon.pipeline.monitor
        _feed(daemon, as_logged(synthesize_drive(SEED, 1.0, "phone"), None, QUANTUM_DEG), 60.0)
        assert daemon.quantum is not None and daemon.quantum.quantum is not None
        _, offline = phone_monitors()
        monitor = daemon.pipeline.monitor
        assert monitor is not before and daemon.recorder.monitor is monitor  # type: ignore[attr-defined]
        assert monitor.detector.calibration.speed_threshold_mps == pytest.approx(
            offline.detector.calibration.speed_threshold_mps, rel=1e-5)
    finally:
        bus.shutdown()
