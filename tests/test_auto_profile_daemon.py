"""The daemon with ``detector.profile = "auto"`` (the demo's config names no profile): it
judges nothing until the receiver has shown its profile, then judges with that one, end to
end over python-can's virtual bus."""

from __future__ import annotations

import dataclasses
import logging
import re
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from gpsguard.config import load_config
from gpsguard.frames import DaemonState, FrameCodec
from gpsguard.runtime.assemble import build_daemon
from gpsguard.runtime.clock import SystemClock
from gpsguard.runtime.service import Daemon
from gpsguard.runtime.state import AdaptiveState, StateStore
from gpsguard_tools.auto_profile_bench import drive_nmea
from gpsguard_tools.demo import demo_config_text, run_scenario
from gpsguard_tools.drive import Drive
from gpsguard_tools.synth import synthesize_drive

SPEED = 5.0
SEED = 4111


def rmc_only(_t_rel_s: float, data: bytes) -> bytes:
    """The epoch's RMC alone: a receiver that says nothing of its fix's quality or σ."""
    lines = [line for line in data.decode("ascii").splitlines(keepends=True)
             if line[3:6] == "RMC"]
    return "".join(lines).encode("ascii")


Filter = Callable[[float, bytes], bytes] | None


def _ending_with_its_last_fix(drive: Drive) -> Drive:
    """The drive's CAN streams cut at its last fix (a 1 Hz receiver's comes up to 1 s before
    the end), so that STATUS never sees the GPS stop while the car drives on."""
    end_s = float(drive.gps_t_s[-1])
    speed, yaw = drive.speed_t_s <= end_s, drive.yaw_t_s <= end_s
    return dataclasses.replace(drive, speed_t_s=drive.speed_t_s[speed],
                               speed_kmh=drive.speed_kmh[speed], yaw_t_s=drive.yaw_t_s[yaw],
                               yaw_rate_dps_cw=drive.yaw_rate_dps_cw[yaw])


@pytest.mark.parametrize(("profile", "nmea_filter", "rule"), [
    ("consumer", None, "fix-quality"),  # GGA quality 1 (replay.receiver_output)
    ("hdd-like", None, "rtk-quality"),  # GGA quality 4 and a GST
    ("hdd-like", rmc_only, "noise"),
    ("consumer", rmc_only, "noise"),
    ("phone", None, "rate"),  # 1 Hz, GGA quality 1 and its HDOP
])
def test_auto_judges_a_drive_with_the_profile_its_receiver_shows(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, profile: str, nmea_filter: Filter,
        rule: str) -> None:
    caplog.set_level(logging.INFO, logger="gpsguard")
    drive = _ending_with_its_last_fix(synthesize_drive(SEED, 0.5, profile))
    # every fix at its recorded time, as its receiver sends it (the phone's 1 Hz included)
    result = run_scenario(tmp_path, SPEED, drive, [], nmea_filter, announce=False,
                          gps_rate_hz=None)
    chosen = [r.getMessage() for r in caplog.records if "receiver profile " in r.getMessage()]
    assert len(chosen) == 1, chosen
    assert f"receiver profile {profile} (auto) chosen from " in chosen[0], chosen[0]
    assert f" by {rule}: " in chosen[0]
    waited = re.search(r"; (\d+) epochs before it were not judged", chosen[0])
    assert waited is not None and (int(waited[1]) > 0) == (rule != "rtk-quality"), chosen[0]
    states = [int(s["STATE"]) for _, s in result.capture.status]
    # starting while the profile is chosen (fixes come, none is judged), then ok for good
    first_ok = states.index(DaemonState.OK)
    assert set(states[:first_ok]) == {DaemonState.STARTING}
    assert set(states[first_ok:]) == {DaemonState.OK}, states
    assert result.false_alarms == 0


@pytest.fixture
def auto_daemon(tmp_path: Path) -> Iterator[Daemon]:
    (tmp_path / "gpsguard.toml").write_text(demo_config_text(tmp_path, "test-auto", "/dev/null"))
    bus = can.Bus(interface="virtual", channel="test-auto", receive_own_messages=False)
    yield build_daemon(load_config(tmp_path / "gpsguard.toml"), bus, SystemClock())
    bus.shutdown()


def test_while_choosing_no_epoch_is_judged_and_status_says_starting(auto_daemon: Daemon) -> None:
    daemon, profile = auto_daemon, auto_daemon.profile
    assert profile is not None and profile.pending
    ten_fixes = drive_nmea(synthesize_drive(SEED, 0.5, "consumer"), 10.0, seconds=0.95)
    daemon._on_nmea(ten_fixes, daemon.clock.monotonic())
    daemon._on_nmea(b"", daemon.clock.monotonic() + 1.0)  # the last epoch completes by timeout
    for epoch in daemon.nmea.flush(daemon.clock.monotonic() + 1.0):
        daemon._on_epoch(epoch)
    assert profile.pending and profile.waiting_epochs == 10
    placed = daemon.pipeline.placer.counts
    assert placed.placed == 0 and daemon.pipeline.judged_fixes == 0  # none placed, none judged
    status = FrameCodec().decode(daemon._status())
    assert status["STATE"] == DaemonState.STARTING and status["GPS_FIX"] == 1
    assert daemon.notifier.status_text == ("starting: choosing the receiver profile (auto, 10 "
                                           "fixes so far)")


def test_the_choice_swaps_in_its_profiles_detector_and_its_saved_state(
        auto_daemon: Daemon) -> None:
    daemon, profile = auto_daemon, auto_daemon.profile
    assert profile is not None and daemon.state_store is not None
    rtk = profile.parts["hdd-like"]
    daemon._save_state()  # nothing learnt while choosing: nothing saved
    assert not daemon.state_store.path.exists()
    StateStore(daemon.state_store.path.parent,
               {"model_identity": rtk.model.identity, "calibration_sha256": rtk.calibration_sha256,
                "mode": "gpsguard"}).save(AdaptiveState(345_678, 0.031, 0.012))
    data = drive_nmea(synthesize_drive(SEED, 0.5, "hdd-like"), 10.0, quality=4, seconds=0.25)
    daemon._on_nmea(data, daemon.clock.monotonic())
    assert profile.choice is not None and profile.choice.profile == "hdd-like"
    assert daemon.pipeline.monitor is rtk.monitor and daemon.pipeline.predictor is rtk.model
    assert daemon.recorder.identity["model_identity"] == rtk.model.identity  # type: ignore[attr-defined]
    assert rtk.monitor.detector.dbscan.state()[0] == 345_678
    daemon._status()
    assert daemon.notifier.status_text is not None
    assert daemon.notifier.status_text.endswith("profile hdd-like (auto)")
