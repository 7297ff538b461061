"""The CAN-wait gate: an epoch waits for its CAN frames, longer while the receiver is behind,
and never longer than ``CAN_WAIT_S + CAN_BEHIND_MAX_S``."""

from __future__ import annotations

import math

import pytest

from gpsguard.nmea import GpsEpoch
from gpsguard.runtime.can_gate import CAN_BEHIND_MAX_S, CAN_RECHECK_S, CAN_WAIT_S, CanGate
from gpsguard.runtime.pipeline import PlacedEpoch


def placed(t_s: float) -> PlacedEpoch:
    """An epoch whose fix is at ``t_s`` on the daemon clock (the gate reads nothing else)."""
    epoch = GpsEpoch(t_s, None, True, 48.1, 11.5, None, None, None, None, 1, ("GGA",), t_s, ())
    return PlacedEpoch(epoch, t_s, t_s)


class Frames:
    """Which epochs have their CAN frames (by fix time)."""

    def __init__(self) -> None:
        self.up_to_s = -math.inf

    def ready(self, epoch: PlacedEpoch) -> bool:
        return epoch.t_s <= self.up_to_s


def test_epochs_go_in_order_once_their_frames_are_in() -> None:
    frames = Frames()
    gate = CanGate(frames.ready)
    for t in (10.0, 10.1, 10.2):
        gate.add(placed(t))
    assert gate.release(10.21) == [] and len(gate) == 3
    frames.up_to_s = 10.15
    assert [p.t_s for p in gate.release(10.22)] == [10.0, 10.1]
    assert len(gate) == 1


def test_with_the_receiver_keeping_up_an_epoch_waits_can_wait_s() -> None:
    gate = CanGate(Frames().ready)
    gate.add(placed(10.0))
    gate.polled_s = 10.0 + CAN_WAIT_S  # the receive thread has looked at the bus since
    assert gate.wake_s(10.1) == pytest.approx(10.0 + CAN_WAIT_S)
    assert gate.release(10.0 + CAN_WAIT_S - 0.01) == []
    assert len(gate.release(10.0 + CAN_WAIT_S)) == 1


def test_a_receiver_behind_or_not_looking_makes_epochs_wait_longer_but_bounded() -> None:
    gate = CanGate(Frames().ready)
    gate.add(placed(10.0))
    gate.on_frame(receipt_s=10.0, t_s=9.0)  # frames are taken 1 s after their stamps
    assert gate.release(10.0 + CAN_WAIT_S + 0.5) == []
    assert gate.release(10.0 + CAN_WAIT_S + 1.0) == []  # the thread has not looked since
    gate.polled_s = 10.0 + CAN_WAIT_S
    assert len(gate.release(10.0 + CAN_WAIT_S + 1.0)) == 1
    gate.add(placed(20.0))  # a thread that never looks again holds an epoch only so long
    assert gate.wake_s(20.0 + 3.0) == pytest.approx(20.0 + 3.0 + CAN_RECHECK_S)
    assert len(gate.release(20.0 + CAN_WAIT_S + CAN_BEHIND_MAX_S)) == 1


def test_a_bus_said_to_be_gone_holds_epochs_only_can_wait_s() -> None:
    gate = CanGate(Frames().ready)
    gate.on_frame(receipt_s=10.0, t_s=8.0)
    gate.failing = True
    gate.add(placed(10.0))
    assert len(gate.release(10.0 + CAN_WAIT_S)) == 1
