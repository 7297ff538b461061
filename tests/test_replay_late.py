"""A replayer that cannot keep up, on a bus that stamps frames on arrival.

SocketCAN (and a real adapter) stamps each frame when it arrives, whatever time the sender
meant it for. A replayer slower than real time (the emulated bench VM fell 60 s behind a
2-minute drive in one CI run) then sends the vehicle's frames later and later while the GPS
epochs keep their own UTC: the daemon sees the speedometer lag the GPS, and at the car's
take-off the default detector raises a "stop" alarm (speedometer 0 while the GPS moves).
``Replayer.max_late_s`` skips what is overdue instead, so what the daemon receives is true.

Here the bench's situation on the host: a python-can ``virtual`` channel whose sender stamps
each frame on sending (as SocketCAN would) and is 10–15 % too slow for the drive's frame rate.
The control (no limit) must raise the false alarm; with the default limit there is none.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import can
import pytest

from gpsguard.frames import DaemonState, FrameCodec
from gpsguard_tools import demo
from gpsguard_tools.replay import MAX_LATE_S, drive_events
from gpsguard_tools.replay_cli import attacked_track
from gpsguard_tools.synth import synthesize_drive

SPEED = 5.0
SEED, MINUTES = 12, 0.75
"""The drive of the bench's CAN-faults test: it stands for 13 s, then pulls away."""
SEND_S = 1.1e-3
"""Real seconds each send takes: 200 frames a second at 5 × need 1.0 ms."""


class SlowArrivalStamped(can.BusABC):
    """The replayer's bus as SocketCAN behaves, with a sender too slow for its schedule."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.channel_info = "stamped on arrival"
        super().__init__(channel="arrival")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        time.sleep(SEND_S)
        msg.timestamp = time.monotonic() * SPEED  # now, on a clock at the replay's rate
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def _replay(tmp_path: Path, max_late_s: float) -> demo.ScenarioResult:
    drive = synthesize_drive(SEED, MINUTES)
    events = list(drive_events(drive, attacked_track(drive, [], 10.0), FrameCodec()))
    return demo.run_events(tmp_path, SPEED, lambda ch, port, d: demo.demo_config_text(d, ch, port),
                           events, [], announce=False, max_late_s=max_late_s,
                           wrap_sender=SlowArrivalStamped)


@pytest.mark.slow
def test_a_slow_replayer_skips_what_is_overdue_and_raises_no_false_alarm(tmp_path: Path) -> None:
    squeezed = _replay(tmp_path / "no-limit", math.inf)
    print(f"no limit: {squeezed.false_alarms} false alarms, onsets {squeezed.capture.onsets()}, "
          f"largest lateness {squeezed.facts['replay_late_s']:.2f} s")
    assert squeezed.facts["replay_late_s"] > 1.0  # the sender did fall behind
    assert squeezed.false_alarms >= 1  # the control: the squeezed drive looks attacked

    kept = _replay(tmp_path / "limit", MAX_LATE_S)
    facts = kept.facts
    print(f"limit {MAX_LATE_S * 1e3:.0f} ms: {kept.false_alarms} false alarms; skipped "
          f"{facts['replay_skipped_frames']} of {facts['replay_skipped_frames'] + facts['frames']} "
          f"frames, {len(facts['replay_gaps'])} gaps of 0.1 s or more")
    assert facts["replay_skipped_frames"] > 0 and facts["replay_late_s"] < 1.0
    assert kept.false_alarms == 0 and not any(s["ACTIVE"] for _, s in kept.capture.alerts)
    # the daemon kept judging: STATUS says ok once the car is moving, after the first second
    states = [int(s["STATE"]) for t, s in kept.capture.status if t - kept.start_s > 15.0]
    assert states and states.count(DaemonState.OK) >= 0.8 * len(states), states
