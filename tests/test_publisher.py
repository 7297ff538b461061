"""The daemon's outputs (``runtime.publisher``): a bus that refuses frames is counted and said
once per outage; STATUS tells systemd the same as the bus."""

from __future__ import annotations

import logging

import can
import pytest

from gpsguard.core.alarm import AlarmState
from gpsguard.frames import DaemonState, FrameCodec
from gpsguard.runtime.input_report import Counters
from gpsguard.runtime.notify import SystemdNotifier
from gpsguard.runtime.publisher import Publisher


class FlakyBus:
    def __init__(self) -> None:
        self.down = False
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message) -> None:
        if self.down:
            raise can.CanOperationError("Transmit buffer full")
        self.sent.append(msg)


def _status(publisher: Publisher, state: DaemonState, noisy: bool = False) -> can.Message:
    return publisher.status(state, None, None, None, 0, 0, 0, True, AlarmState.CALM, 0, noisy)


def test_a_refused_frame_is_counted_and_said_once_per_outage(
        caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="gpsguard")
    bus, counters = FlakyBus(), Counters()
    publisher = Publisher(bus.send, FrameCodec(), SystemdNotifier(None), counters.count)
    publisher.send(_status(publisher, DaemonState.OK))
    bus.down = True
    for _ in range(5):
        publisher.send(_status(publisher, DaemonState.OK))
    bus.down = False
    publisher.send(_status(publisher, DaemonState.OK))
    said = [r.getMessage() for r in caplog.records]
    assert counters.extra == {"send_errors": 5}
    assert len(bus.sent) == 2
    assert sum("cannot send 0x5a1: Transmit buffer full" in m for m in said) == 1, said
    assert said.count("CAN send recovered") == 1


def test_status_says_each_change_once_and_tells_systemd_of_a_noisy_receiver(
        caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="gpsguard")
    notifier = SystemdNotifier(None)
    publisher = Publisher(FlakyBus().send, FrameCodec(), notifier, Counters().count)
    for state in (DaemonState.STARTING, DaemonState.OK, DaemonState.OK):
        _status(publisher, state)
    assert [r.getMessage() for r in caplog.records] == ["state starting -> ok"]
    assert notifier.status_text == "ok"
    frame = FrameCodec().decode(_status(publisher, DaemonState.OK, noisy=True))
    assert frame["RECEIVER_NOISY"] == 1
    assert notifier.status_text == "ok: receiver noisier than its profile"
