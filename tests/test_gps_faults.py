"""The GPS device vanishes under a running daemon and comes back (USB unplug, pty closed).

The daemon runs in-process at 5x real time (``gpsguard_tools.demo``) and reads its GPS through
a symlink, as udev names a receiver (/dev/gps0): the harness closes the pty mid-sentence,
removes the link, and later points it at a new pty.
"""

from __future__ import annotations

import numpy as np
import pytest

from gpsguard.core.detector import AttackType
from gpsguard.frames import DaemonState
from gpsguard.runtime.gps_source import GPS_BACKOFF
from gpsguard_tools.attacks import AttackSpec
from gpsguard_tools.demo import ScenarioResult, run_scenario
from gpsguard_tools.evaluate import attack_track
from gpsguard_tools.prepare import prepare_drive
from gpsguard_tools.synth import synthesize_drive

SPEED = 5.0
GONE = ((40.0, 43.0), (70.0, 90.0))
"""Drive seconds without the device: a 3 s USB glitch, then 20 s unplugged."""
SETTLE_S = 8.0
"""After the device is back: reconnect (at most Backoff.max_s) and the first verdicts."""


def attack_after(drive_seed: int, not_before_s: float) -> tuple[AttackSpec, float]:
    """A turn-by-turn attack at the first epoch after ``not_before_s`` (drive s) moving ≥ 8 m/s."""
    drive = synthesize_drive(drive_seed, 3.0)
    track = attack_track(prepare_drive(drive))
    start = track.epoch_t_s[0]
    moving = (track.epoch_t_s >= start + not_before_s) & (track.speed_mps >= 8.0)
    onset = float(track.epoch_t_s[np.flatnonzero(moving)[0]])
    return AttackSpec("turn-by-turn", onset, 2.0, 10.0, 60.0), onset - start


@pytest.fixture(scope="module")
def unplugged(tmp_path_factory: pytest.TempPathFactory) -> tuple[ScenarioResult, float]:
    spec, onset_rel_s = attack_after(77, GONE[-1][1] + 20.0)
    result = run_scenario(tmp_path_factory.mktemp("unplug"), SPEED, synthesize_drive(77, 3.0),
                          [spec], announce=False, device_gone=GONE)
    return result, onset_rel_s


def states_between(result: ScenarioResult, a: float, b: float) -> list[int]:
    return [int(s["STATE"]) for t, s in result.capture.status if a <= t - result.start_s < b]


@pytest.mark.slow
def test_status_says_gps_unavailable_while_the_device_is_gone(
        unplugged: tuple[ScenarioResult, float]) -> None:
    result, _ = unplugged
    for a, b in GONE:
        during = states_between(result, a + 1.0, b)
        assert during and all(s == DaemonState.GPS_UNAVAILABLE for s in during), (a, during)


@pytest.mark.slow
def test_the_daemon_reconnects_and_reports_ok_again(unplugged: tuple[ScenarioResult, float]) -> None:
    result, onset_rel_s = unplugged
    stats = result.facts["gps_source"]
    assert (stats.outages, stats.reconnects) == (2, 2)
    for (a, b), outage_s in zip(GONE, stats.outage_s, strict=True):
        print(f"device gone {b - a:.0f} s: reconnected {outage_s - (b - a):.2f} s after it was back")
        assert b - a <= outage_s <= b - a + GPS_BACKOFF.max_s + 2.0
    ends = [b for _, b in GONE[1:]] + [onset_rel_s]
    for (_, back), until in zip(GONE, ends, strict=True):
        after = states_between(result, back + SETTLE_S, min(until, back + 20.0))
        assert after and all(s == DaemonState.OK for s in after), (back, after)


@pytest.mark.slow
def test_no_alert_across_the_unplugs_and_detection_resumes_after_them(
        unplugged: tuple[ScenarioResult, float]) -> None:
    result, _ = unplugged
    assert result.false_alarms == 0
    [outcome] = result.outcomes
    print(f"attack at {outcome.onset_s:.1f} s, alert at {outcome.detected_s} s as {outcome.detected_as}")
    assert outcome.detected_s is not None and outcome.type_correct, outcome
    assert outcome.detected_as == AttackType.TURN_BY_TURN.label


@pytest.mark.slow
def test_the_sentence_cut_by_the_unplug_is_dropped_not_glued(
        unplugged: tuple[ScenarioResult, float]) -> None:
    bad = unplugged[0].facts["nmea_bad"]
    assert bad["truncated"] == len(GONE)  # the harness pulls the cable mid-sentence each time
    assert bad["checksum_error"] == 0
