"""The daemon in-process: a virtual CAN bus, a pty GPS, a replayed drive with attacks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gpsguard.artifacts import bundled_path, gpsguard_monitor, load_model
from gpsguard.frames import CounterChecker, DaemonState
from gpsguard_tools.demo import ScenarioResult, run_demo, run_scenario
from gpsguard_tools.drive import Drive
from gpsguard_tools.prepare import epoch_fixes, predict_bodies, prepare_drive, run_monitor
from gpsguard_tools.replay_cli import attacked_track
from gpsguard_tools.synth import synthesize_drive

SPEED = 5.0
STALL_REAL_S = 0.5
"""The longest this process's daemon loop may not run (real s) in the 1 Hz STATUS check."""
EPOCH_S = 0.1


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> ScenarioResult:
    return run_demo(tmp_path_factory.mktemp("demo"), SPEED)


def offline_onsets(drive: Drive, result: ScenarioResult) -> list[float]:
    """When the same core, run offline on the same 10 Hz GPS, first raises the alarm."""
    from gpsguard_tools.demo import script_attacks

    specs = script_attacks(drive)
    track = attacked_track(drive, specs, 10.0)
    gps10 = Drive(drive.name, drive.speed_t_s, drive.speed_kmh, drive.yaw_t_s,
                  drive.yaw_rate_dps_cw, track.t_s, track.lat_deg, track.lon_deg)
    prepared = prepare_drive(gps10)
    model = load_model(bundled_path("model.npz"))
    monitor = gpsguard_monitor(bundled_path("calibration.json"), model)
    fixes = epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m)
    run = run_monitor(monitor, prepared, predict_bodies(prepared, model), fixes)
    onsets = []
    for spec in specs:
        hits = np.flatnonzero(run.alarmed & (prepared.epoch_t_s > spec.onset_s))
        onsets.append(float(prepared.epoch_t_s[hits[0]] - result.start_s))
    return onsets


@pytest.mark.slow
def test_every_attack_alerts_with_the_right_type_and_nothing_else(demo: ScenarioResult) -> None:
    assert [o.type for o in demo.outcomes] == ["turn-by-turn", "overshoot", "stop", "small-bias"]
    for outcome in demo.outcomes:
        assert outcome.detected_s is not None, outcome
        assert outcome.type_correct, outcome
    assert demo.false_alarms == 0


@pytest.mark.slow
def test_alerts_come_within_two_epochs_of_where_the_core_can_first_see_the_attack(
        demo: ScenarioResult) -> None:
    from gpsguard_tools.demo import DEMO_MINUTES, DEMO_SEED

    reference = offline_onsets(synthesize_drive(DEMO_SEED, DEMO_MINUTES), demo)
    for outcome, offline_s in zip(demo.outcomes, reference, strict=True):
        assert outcome.detected_s is not None
        # 2 GPS epochs, plus the frame's trip through the bus at 5x real time
        assert outcome.detected_s <= offline_s + 2 * EPOCH_S + 0.1, (outcome, offline_s)
        assert outcome.detected_s >= offline_s - EPOCH_S, (outcome, offline_s)


@pytest.mark.slow
def test_status_at_1_hz_and_every_frame_passes_counter_and_crc(demo: ScenarioResult) -> None:
    times = np.array([t for t, _ in demo.capture.status])
    gaps = np.diff(times)
    assert times.size >= 0.9 * demo.facts["duration_s"]
    assert np.median(gaps) == pytest.approx(1.0, abs=0.02)
    # at 5x real time a 25 ms hiccup of the test machine is 0.125 s here
    assert np.mean(np.abs(gaps - 1.0) < 0.1) >= 0.97
    # a late STATUS goes out late, not never: a gap is 1 s plus how long the loop did not run.
    # This process also runs the replayer; a loaded CI machine held the loop for 0.21 s real
    # once (a 2.06 s gap at 5x), so up to STALL_REAL_S is allowed. The vcan bench checks
    # STATUS at real time (median period within 10 ms, no counter lost but in the link outage)
    assert gaps.max() < 1.0 + STALL_REAL_S * SPEED, gaps.max()
    for frames in (demo.capture.status, demo.capture.alerts):
        checker = CounterChecker()
        for _, signals in frames:
            assert signals["crc_ok"]
            checker.check(int(signals["COUNTER"]))
        assert checker.lost_total == 0 and checker.repeated_total == 0
    # ALERT repeats at >= 10 Hz while an alarm is active
    active = np.array([t for t, s in demo.capture.alerts if s["ACTIVE"]])
    assert np.median(np.diff(active)) <= 0.1 + 0.01


@pytest.mark.slow
def test_status_and_alert_carry_the_alarm_machines_state_as_the_alarm_they_report(
        demo: ScenarioResult) -> None:
    latched = {2, 3}  # raised, clearing (docs/can-frames.md, ALARM_STATE)
    for _, s in demo.capture.status:
        assert bool(s["ALARM_LATCHED"]) == (int(s["ALARM_STATE"]) in latched)
        assert (int(s["STATE"]) == DaemonState.SPOOFING) == bool(s["ALARM_LATCHED"]), s
    active = {int(s["ALARM_STATE"]) for _, s in demo.capture.alerts if s["ACTIVE"]}
    ended = {int(s["ALARM_STATE"]) for _, s in demo.capture.alerts if not s["ACTIVE"]}
    # every alarm is raised, then clears through clearing (the GPS agrees for a while)
    assert active == latched and ended == {0}, (active, ended)


@pytest.mark.slow
def test_a_gps_outage_reports_gps_unavailable_and_never_spoofing(tmp_path: Path) -> None:
    drive = synthesize_drive(77, 3.0)

    def outage(t_rel_s: float, data: bytes) -> bytes | None:
        return None if 100.0 <= t_rel_s < 115.0 else data

    result = run_scenario(tmp_path, SPEED, drive, [], outage, announce=False)
    states = [(t - result.start_s, int(s["STATE"])) for t, s in result.capture.status]
    during = [state for t, state in states if 103.0 <= t < 114.0]
    assert during and all(state == DaemonState.GPS_UNAVAILABLE for state in during)
    after = [state for t, state in states if t > 125.0]
    assert after and all(state == DaemonState.OK for state in after)
    assert not any(s["ACTIVE"] for _, s in result.capture.alerts)
    assert result.false_alarms == 0
