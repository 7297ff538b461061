"""A 60 s GPS outage (a tunnel) while driving, then the fix back some 0.5–1.5 km further on:
no false alarm, the windows and the heading start again, and an attack after it is detected.

Offline on the core over several synthetic drives, and once through the whole daemon.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from gpsguard.artifacts import bundled_path, gpsguard_monitor, load_model
from gpsguard.core.detector import AttackType
from gpsguard.core.monitor import GpsFix
from gpsguard.frames import DaemonState
from gpsguard_tools.drive import Drive
from gpsguard_tools.prepare import epoch_fixes, predict_bodies, prepare_drive
from gpsguard_tools.replay_cli import attacked_track, plan_attacks
from gpsguard_tools.synth import synthesize_drive

TUNNEL_S = 60.0
ATTACK_AFTER_S = 20.0
"""The attack starts this long after the fix is back."""
SPEED = 5.0


@dataclass(frozen=True)
class Tunnel:
    start_s: float
    """From the drive's first fix."""
    attack_onset_s: float

    @property
    def end_s(self) -> float:
        return self.start_s + TUNNEL_S


def tunnel_in(drive: Drive) -> Tunnel:
    """A tunnel 10 s into the first stretch the car drives at >= 5 m/s for >= 100 s."""
    stretch = next(s for s in drive.metadata["moving_stretches"] if s["end_s"] - s["start_s"] >= 100)
    start = float(stretch["start_s"]) + 10.0
    return Tunnel(start, start + TUNNEL_S + ATTACK_AFTER_S)


def gps_at(drive: Drive, track_drive: Drive) -> Drive:
    return Drive(drive.name, drive.speed_t_s, drive.speed_kmh, drive.yaw_t_s,
                 drive.yaw_rate_dps_cw, track_drive.gps_t_s, track_drive.lat_deg,
                 track_drive.lon_deg)


@dataclass
class OfflineRun:
    flagged_rel_s: list[float]
    flagged_types: list[AttackType]
    decided_rel_s: list[float]
    heading_known_at_reacquisition: bool
    jump_m: float
    """How far the car went in the tunnel (GPS, first fix after minus last fix before)."""
    reacquired_rel_s: float


def run_offline(drive: Drive, tunnel: Tunnel, attacked: bool) -> OfflineRun:
    specs = (plan_attacks(drive, [("small-bias", {"onset": tunnel.attack_onset_s})], seed=0)
             if attacked else [])
    track = attacked_track(drive, specs, 10.0)
    prepared = prepare_drive(Drive(drive.name, drive.speed_t_s, drive.speed_kmh, drive.yaw_t_s,
                                   drive.yaw_rate_dps_cw, track.t_s, track.lat_deg,
                                   track.lon_deg))
    model = load_model(bundled_path("model.npz"))
    monitor = gpsguard_monitor(bundled_path("calibration.json"), model)
    rel = prepared.epoch_t_s - prepared.epoch_t_s[0]
    fixes: list[GpsFix | None] = [
        None if tunnel.start_s <= r < tunnel.end_s else fix
        for fix, r in zip(epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m), rel,
                          strict=True)]
    bodies = predict_bodies(prepared, model)
    out = OfflineRun([], [], [], True, 0.0, np.nan)
    before: GpsFix | None = None
    back = False
    for k, (motion, body, fix) in enumerate(zip(prepared.motions, bodies, fixes, strict=True)):
        if motion is None or body is None:  # as prepare.monitor_verdicts does
            monitor.sensors_lost()
            continue
        if fix is not None and rel[k] >= tunnel.end_s and not back:
            back = True
            out.reacquired_rel_s = float(rel[k])
            out.heading_known_at_reacquisition = monitor.reference.heading_known
            if before is not None:
                out.jump_m = float(np.hypot(fix.east_m - before.east_m,
                                            fix.north_m - before.north_m))
        if fix is not None and rel[k] < tunnel.start_s:
            before = fix
        verdict = monitor.update(motion, body, fix)
        if verdict is not None:
            out.decided_rel_s.append(float(rel[k]))
            if verdict.anomalous:
                out.flagged_rel_s.append(float(rel[k]))
                out.flagged_types.append(verdict.attack)
    return out


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6])
def test_a_tunnel_never_alarms_and_the_core_starts_again_after_it(seed: int) -> None:
    drive = synthesize_drive(seed, 6.0)
    tunnel = tunnel_in(drive)
    clean = run_offline(drive, tunnel, attacked=False)
    assert clean.flagged_rel_s == []
    assert clean.jump_m > 300.0  # reacquired far from where the fix was lost
    assert not clean.heading_known_at_reacquisition  # heading forgotten: the car turned unseen
    # nothing compared across the gap, not even the first fix after it; the second is
    resumed = [t for t in clean.decided_rel_s if t > tunnel.start_s + 0.05]
    assert resumed and resumed[0] == pytest.approx(clean.reacquired_rel_s + 0.1, abs=0.01)
    attacked = run_offline(drive, tunnel, attacked=True)
    assert attacked.flagged_rel_s, "the attack after the tunnel went unseen"
    assert tunnel.attack_onset_s <= attacked.flagged_rel_s[0] <= tunnel.attack_onset_s + 2.0
    # and seen as it is without the tunnel: same first epoch, same type
    no_tunnel = run_offline(drive, Tunnel(-10 * TUNNEL_S, tunnel.attack_onset_s), attacked=True)
    assert attacked.flagged_rel_s[0] == no_tunnel.flagged_rel_s[0]
    assert attacked.flagged_types[0] is no_tunnel.flagged_types[0]


@pytest.mark.slow
def test_a_tunnel_in_the_daemon_shows_gps_unavailable_and_the_next_attack_alerts(
        tmp_path: Path) -> None:
    from gpsguard_tools.demo import run_scenario

    drive = synthesize_drive(5, 4.0)  # its small-bias is typed small-bias (seed 3's: overshoot)
    tunnel = tunnel_in(drive)
    specs = plan_attacks(drive, [("small-bias", {"onset": tunnel.attack_onset_s})], seed=0)
    t_first_fix = float(drive.gps_t_s[0])

    def in_tunnel(t_rel_s: float, data: bytes) -> bytes | None:
        return None if tunnel.start_s <= t_rel_s < tunnel.end_s else data

    result = run_scenario(tmp_path, SPEED, drive, specs, in_tunnel, announce=False)
    offset = result.start_s - t_first_fix  # t_rel (replay start) vs the drive's first fix
    states = [(t - result.start_s + offset, int(s["STATE"])) for t, s in result.capture.status]
    during = [s for t, s in states if tunnel.start_s + 4.0 <= t < tunnel.end_s]
    assert during and all(s == DaemonState.GPS_UNAVAILABLE for s in during), states
    after = [s for t, s in states if tunnel.end_s + 3.0 <= t < tunnel.attack_onset_s]
    assert after and all(s == DaemonState.OK for s in after), states
    (outcome,) = result.outcomes
    assert outcome.detected_s is not None and outcome.type_correct, outcome
    assert outcome.delay_s is not None and outcome.delay_s <= 2.0, outcome
    assert result.false_alarms == 0
