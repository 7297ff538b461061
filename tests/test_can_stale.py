"""The vehicle's CAN frames stop for a while (an ECU off the bus), the GPS goes on: STATUS says
can_stale, no alarm, and once the frames are back everything is ok again. In-process daemon on
a virtual bus; the bench (tests/bench/test_can_faults.py) does the same on vcan0 with error
frames and the link going away."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from gpsguard.frames import DaemonState, FrameCodec
from gpsguard_tools.demo import demo_config_text, run_events
from gpsguard_tools.replay import Event, drive_events, gps_track
from gpsguard_tools.synth import synthesize_drive

SILENT = (40.0, 60.0)
SPEED = 5.0


def without_can(events: Iterator[Event], t0: float) -> Iterator[Event]:
    for event in events:
        if event.kind == "can" and SILENT[0] <= event.t_s - t0 < SILENT[1]:
            continue
        yield event


@pytest.mark.slow
def test_silent_can_inputs_report_can_stale_and_never_spoofing(tmp_path: Path) -> None:
    drive = synthesize_drive(21, 1.5)
    track = gps_track(drive, 10.0)
    t0 = min(float(drive.speed_t_s[0]), float(track.t_s[0]))
    events = without_can(drive_events(drive, track, FrameCodec()), t0)
    result = run_events(tmp_path, SPEED, lambda ch, port, d: demo_config_text(d, ch, port),
                        events, [], announce=False)
    states = [(t - result.start_s, int(s["STATE"])) for t, s in result.capture.status]
    during = [s for t, s in states if SILENT[0] + 2.0 <= t < SILENT[1]]
    assert during and all(s == DaemonState.CAN_STALE for s in during), states
    after = [s for t, s in states if SILENT[1] + 2.0 <= t]
    assert after and all(s == DaemonState.OK for s in after), states
    before = [s for t, s in states if 10.0 <= t < SILENT[0]]
    assert before and all(s == DaemonState.OK for s in before), states
    assert not any(s["ACTIVE"] for _, s in result.capture.alerts)
