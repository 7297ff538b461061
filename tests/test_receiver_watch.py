"""A receiver noisier than its profile is reported (log, STATUS RECEIVER_NOISY), not alarmed:
the watch on its own, and the daemon end to end over python-can's virtual bus."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np
import pytest

from gpsguard.frames import FrameCodec
from gpsguard.receiver_watch import (
    CM_LEVEL_SIGMA_M,
    MIN_PAIRS,
    WINDOW_PAIRS,
    NoiseWatch,
    expected_sigma_m,
)
from gpsguard_tools.demo import (
    DEMO_MINUTES,
    DEMO_SEED,
    demo_config_text,
    run_events,
    run_scenario,
    script_attacks,
)
from gpsguard_tools.drive import Drive
from gpsguard_tools.replay import drive_events
from gpsguard_tools.replay_cli import attacked_track
from gpsguard_tools.synth import synthesize_drive


def _feed(watch: NoiseWatch, sigma_m: float, n: int, rng: np.random.Generator,
          t0_s: float = 0.0, standstill: bool = True, dt_s: float = 1.0) -> list[bool]:
    """``n`` fixes ``dt_s`` apart whose displacements have per-axis σ ``sigma_m``; the
    findings the watch reported on the way."""
    found = []
    for k in range(n):
        de, dn = rng.normal(0.0, sigma_m, 2)
        report = watch.observe(t0_s + k * dt_s, (float(de), float(dn)), standstill)
        if report is not None:
            found.append(report.noisy)
    return found


def test_a_receiver_with_its_profiles_noise_is_never_reported() -> None:
    watch = NoiseWatch(0.5)
    assert _feed(watch, 0.5, 2000, np.random.default_rng(1)) == []
    assert watch.last is not None and 0.4 < watch.last.sigma_m < 0.6


def test_three_times_the_noise_is_reported_once_and_cleared_once() -> None:
    watch, rng = NoiseWatch(0.5), np.random.default_rng(2)
    assert _feed(watch, 1.5, MIN_PAIRS - 1, rng) == []  # too few to say anything
    assert _feed(watch, 1.5, 200, rng, t0_s=MIN_PAIRS - 1) == [True]
    assert watch.noisy and watch.last is not None
    assert "x the profile's 0.500 m" in watch.last.text
    assert _feed(watch, 0.5, 2 * WINDOW_PAIRS, rng, t0_s=1000.0) == [False]
    assert not watch.noisy


def test_only_consecutive_standstill_fixes_count() -> None:
    rng = np.random.default_rng(3)
    moving = NoiseWatch(0.5)
    assert _feed(moving, 5.0, 500, rng, standstill=False) == []
    gapped = NoiseWatch(0.5)  # fixes 2 s apart: the receiver's wander, not its noise
    assert _feed(gapped, 5.0, 500, rng, dt_s=2.0) == []
    assert moving.last is None and gapped.last is None


def test_multipath_jumps_at_a_standstill_are_not_noise() -> None:
    watch, rng = NoiseWatch(0.5), np.random.default_rng(4)
    found = []
    for k in range(1000):
        de, dn = rng.normal(0.0, 0.5, 2)
        if k % 20 == 0:  # a 15 m jump, and back, every 20 s
            de += 15.0 if k % 40 == 0 else -15.0
        report = watch.observe(float(k), (float(de), float(dn)), True)
        found += [] if report is None else [report.noisy]
    assert found == []


def test_a_cm_level_profile_expects_at_most_the_cm_level_bound() -> None:
    assert expected_sigma_m(0.0) == CM_LEVEL_SIGMA_M
    assert 0.1 < CM_LEVEL_SIGMA_M < 0.2
    assert expected_sigma_m(0.44) == 0.44
    with pytest.raises(ValueError, match="positive"):
        NoiseWatch(0.0)


def _run(tmp_path: Path, drive_profile: str, detector_profile: str) -> list[int]:
    """A 5-minute drive of ``drive_profile``'s receiver (it starts and stops at rest) into
    the daemon configured with ``detector_profile``: STATUS's RECEIVER_NOISY flags."""
    drive = synthesize_drive(61000, 5.0, drive_profile)
    track = attacked_track(drive, [], None)

    def config(channel: str, port: str, out: Path) -> str:
        return demo_config_text(out, channel, port) + (
            f'\n[detector]\nprofile = "{detector_profile}"\n')

    result = run_events(tmp_path, 20.0, config, drive_events(drive, track, FrameCodec()), [],
                        announce=False)
    return [int(s["RECEIVER_NOISY"]) for _, s in result.capture.status]


@pytest.mark.parametrize(("drive_profile", "detector_profile", "noisy"), [
    ("consumer", "hdd-like", True),  # a metre-level receiver under the cm-level profile
    ("consumer", "consumer", False),
    ("hdd-like", "hdd-like", False),
])
def test_the_daemon_reports_a_receiver_noisier_than_its_profile(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, drive_profile: str,
        detector_profile: str, noisy: bool) -> None:
    caplog.set_level(logging.INFO, logger="gpsguard")
    flags = _run(tmp_path, drive_profile, detector_profile)
    warned = [r.getMessage() for r in caplog.records
              if "receiver noisier than its profile" in r.getMessage()]
    assert flags and flags[0] == 0  # nothing said before the standstill was measured
    assert (1 in flags) == noisy, flags
    assert len(warned) == int(noisy), warned
    if noisy:
        assert "x the profile's" in warned[0] and "STATUS RECEIVER_NOISY" in warned[0]


def _first_s(drive: Drive, seconds: float) -> Drive:
    end = float(drive.gps_t_s[0]) + seconds
    gps, speed, yaw = drive.gps_t_s <= end, drive.speed_t_s <= end, drive.yaw_t_s <= end
    return dataclasses.replace(drive, gps_t_s=drive.gps_t_s[gps], lat_deg=drive.lat_deg[gps],
                               lon_deg=drive.lon_deg[gps], speed_t_s=drive.speed_t_s[speed],
                               speed_kmh=drive.speed_kmh[speed], yaw_t_s=drive.yaw_t_s[yaw],
                               yaw_rate_dps_cw=drive.yaw_rate_dps_cw[yaw])


def test_a_fake_drive_off_while_the_car_stands_is_the_spoofer_not_the_receiver(
        tmp_path: Path) -> None:
    # the demo's stop attack: the GPS drives off (its speed ramping up) while the car stands;
    # the detector calls it a stop, and the watch leaves those displacements out
    drive = synthesize_drive(DEMO_SEED, DEMO_MINUTES)
    stop = next(s for s in script_attacks(drive) if s.kind == "stop")
    drive = _first_s(drive, stop.onset_s - float(drive.gps_t_s[0]) + 40.0)
    result = run_scenario(tmp_path, 20.0, drive, [stop], announce=False)
    assert [o.detected_s is not None for o in result.outcomes] == [True]
    assert {int(s["RECEIVER_NOISY"]) for _, s in result.capture.status} == {0}
