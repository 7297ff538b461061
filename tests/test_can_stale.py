"""The vehicle's CAN frames stop for a while (an ECU off the bus), the GPS goes on: STATUS says
can_stale, no alarm, and once the frames are back everything is ok again. In-process daemon on
a virtual bus; the bench (tests/bench/test_can_faults.py) does the same on vcan0 with error
frames and the link going away. And the other way round: a receive thread that stopped
running for a while (a starved process) is not a silent bus."""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from functools import partial
from pathlib import Path
from typing import Any

import can
import pytest

from gpsguard.frames import DaemonState, FrameCodec
from gpsguard.runtime import assemble, can_gate
from gpsguard.runtime.assemble import build_daemon
from gpsguard.runtime.can_gate import CAN_BEHIND_MAX_S
from gpsguard.runtime.scheduler import Schedule
from gpsguard_tools import demo
from gpsguard_tools.demo import ScenarioResult, demo_config_text, run_events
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


STALLS_S = (20.0, 32.0, 44.0)
STALL_S = 1.6
"""Drive seconds the daemon's CAN receive thread stops running, at each of ``STALLS_S``:
longer than the GPS's ``stale_after_s`` (1.5 s), shorter than the longest CAN wait."""
STATUS_PERIOD_S = 0.1
"""STATUS every epoch in the stalled runs, so that no state between two 1 Hz STATUS frames
goes unseen."""


class DaemonBus(can.BusABC):
    """A wrapper around the in-process daemon's bus: sends go through, and each receive goes
    through ``receive``, which a test overrides to run the receive thread late or not at all."""

    def __init__(self, inner: can.BusABC, clock: Any) -> None:
        self.inner = inner
        self.clock = clock
        self.start_s = clock.monotonic()
        self.channel_info = type(self).__name__
        super().__init__(channel=self.channel_info)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def receive(self, timeout: float | None) -> can.Message | None:
        return self.inner.recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.receive(timeout), False

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


def run_wrapped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, wrap: type[DaemonBus],
                events: Iterable[Event], speed: float) -> tuple[DaemonBus, ScenarioResult]:
    """``run_events`` (no attacks) with the daemon's bus wrapped in ``wrap``."""
    buses: list[DaemonBus] = []

    def build(config: Any, bus: can.BusABC, clock: Any) -> Any:
        buses.append(wrap(bus, clock))
        return build_daemon(config, buses[-1], clock)

    monkeypatch.setattr(demo, "build_daemon", build)
    # the drives are hdd-like; named, so the daemon judges from the first fix (auto would
    # first take some seconds of fixes to choose)
    result = run_events(tmp_path, speed, lambda ch, port, d: demo_config_text(d, ch, port)
                        + '\n[detector]\nprofile = "hdd-like"\n', events, [], announce=False)
    buses[0].shutdown()  # the run shut down the bus inside
    return buses[0], result


class StalledReceiver(DaemonBus):
    """Receives block for ``STALL_S`` at each of ``STALLS_S``: the receive thread of a starved
    process. Frames queue up meanwhile, as in a socket."""

    stalled = 0

    def receive(self, timeout: float | None) -> can.Message | None:
        if self.stalled < len(STALLS_S) and self.clock.monotonic() - self.start_s >= STALLS_S[self.stalled]:
            self.stalled += 1
            time.sleep(STALL_S / self.clock.rate)
        return self.inner.recv(timeout)


def _stalled_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> list[tuple[float, int]]:
    monkeypatch.setattr(assemble, "Schedule", partial(Schedule, status_period_s=STATUS_PERIOD_S))
    drive = synthesize_drive(21, 1.0)
    bus, result = run_wrapped(tmp_path, monkeypatch, StalledReceiver,
                              drive_events(drive, gps_track(drive, 10.0), FrameCodec()), 4.0)
    assert isinstance(bus, StalledReceiver) and bus.stalled == len(STALLS_S)
    assert not any(s["ACTIVE"] for _, s in result.capture.alerts)
    return [(t - result.start_s, int(s["STATE"])) for t, s in result.capture.status]


@pytest.mark.slow
def test_a_stalled_receive_thread_is_not_a_silent_bus(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """Epochs wait for the frames a starved receive thread has yet to take, instead of
    calling the bus stale; the control, without the longer wait, does call it stale. And
    the GPS is not called unavailable while its fixes wait longer than ``stale_after_s``."""
    monkeypatch.setattr(can_gate, "CAN_BEHIND_MAX_S", 0.0)
    control = _stalled_run(tmp_path / "control", monkeypatch)
    assert any(s == DaemonState.CAN_STALE for t, s in control if t > 10.0), control
    monkeypatch.setattr(can_gate, "CAN_BEHIND_MAX_S", CAN_BEHIND_MAX_S)
    states = _stalled_run(tmp_path / "waits", monkeypatch)
    after_start = [(round(t, 2), s) for t, s in states if t > 10.0]
    assert len(after_start) > 400, states
    not_ok = [(t, DaemonState(s).label) for t, s in after_start if s != DaemonState.OK]
    assert not not_ok, not_ok
