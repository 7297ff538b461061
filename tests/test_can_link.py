"""The CAN receive thread: a bus whose recv raises is closed and replaced, with backoff."""

from __future__ import annotations

import errno
import logging
import math
import queue
import threading
import time
from typing import Any

import can
import pytest

from gpsguard.runtime.can_link import (
    BACKLOG_S,
    SOCKETCAN_LOGGER,
    Backoff,
    CanLink,
    controller_errors,
)

FAST = Backoff(first_s=0.001, max_s=0.004)
TIMEOUT_S = 10.0


class FakeBus(can.BusABC):
    """Hands out ``frames`` frames, raises ``error`` once, then (after a receive that times
    out when ``quiet``) ``after`` more frames."""

    def __init__(self, name: str, frames: int, error: Exception | None = None,
                 after: int = 0, quiet: bool = True) -> None:
        super().__init__(channel=name)
        self.name = name
        self.script: list[can.Message | Exception | None] = [self._frame()] * frames
        if error is not None:
            self.script.append(error)
        if quiet:
            self.script.append(None)
        self.script += [self._frame()] * after
        self.sent: list[can.Message] = []
        self.closed = threading.Event()

    def _frame(self) -> can.Message:
        return can.Message(arbitration_id=0x1, data=self.name.encode()[:8])

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.script:
            item = self.script.pop(0)
            if isinstance(item, Exception):
                raise item
            if item is None:  # a receive that times out
                self.closed.wait(timeout)
            return item, False
        self.closed.wait(timeout)
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.closed.is_set():
            raise can.CanOperationError("closed")
        self.sent.append(msg)

    def shutdown(self) -> None:
        self.closed.set()
        super().shutdown()


class Opener:
    """A bus factory that fails ``failures`` times (no such device), then opens ``bus``."""

    def __init__(self, failures: int, bus: FakeBus) -> None:
        self.failures = failures
        self.bus = bus
        self.calls = 0

    def __call__(self) -> can.BusABC:
        self.calls += 1
        if self.calls <= self.failures:
            raise can.CanOperationError("Error binding: No such device", errno.ENODEV)
        return self.bus


def run_link(first: FakeBus, opener: Opener | None, frames_wanted: int
             ) -> tuple[CanLink, list[bytes], list[tuple[str, Any]]]:
    frames: queue.Queue[bytes] = queue.Queue()
    events: list[tuple[str, Any]] = []
    link = CanLink(first, opener, lambda m: frames.put(bytes(m.data)),
                   lambda kind, item: events.append((kind, item)), FAST)
    link.start()
    got = [frames.get(timeout=TIMEOUT_S) for _ in range(frames_wanted)]
    return link, got, events


def test_a_vanished_interface_closes_the_bus_and_frames_come_from_a_fresh_one() -> None:
    gone = can.CanOperationError("Error receiving: No such device", errno.ENODEV)
    first, fresh = FakeBus("old", 3, gone, after=5), FakeBus("new", 2)
    opener = Opener(2, fresh)
    link, got, events = run_link(first, opener, 5)
    link.stop()
    assert got == [b"old"] * 3 + [b"new"] * 2
    assert [kind for kind, _ in events] == ["can_error", "can_reopen_failed", "can_reopened",
                                            "can_recovered"]
    assert events[0][1] is gone
    assert "No such device" in str(events[1][1])
    attempts, outage_s = events[2][1]
    assert attempts == 3 and outage_s >= 0.0  # two failed opens (no such device), then one
    assert first.closed.is_set()
    assert link.bus is fresh and fresh.closed.is_set()  # the link shuts what it opened
    assert link.reopens == 1 and link.reopen_failures == 2


def test_failed_reopens_stay_out_of_the_log_and_are_reported_once(
        caplog: pytest.LogCaptureFixture) -> None:
    socketcan_log = logging.getLogger(SOCKETCAN_LOGGER)

    class LoggingOpener(Opener):
        """Logs each failure at ERROR, as python-can's socketcan bus does."""

        def __call__(self) -> can.BusABC:
            if self.calls < self.failures:
                socketcan_log.error("Could not access SocketCAN device vcan0 (No such device)")
            return super().__call__()

    gone = can.CanOperationError("Error receiving: No such device", errno.ENODEV)
    first, fresh = FakeBus("old", 1, gone), FakeBus("new", 2)
    with caplog.at_level(logging.DEBUG):
        link, got, events = run_link(first, LoggingOpener(4, fresh), 3)
        link.stop()
        assert [kind for kind, _ in events] == ["can_error", "can_reopen_failed", "can_reopened",
                                                "can_recovered"]
        assert link.reopen_failures == 4
        assert not [r for r in caplog.records if r.name == SOCKETCAN_LOGGER]
        # only the link's own opens were quiet: the filter is gone, other records pass
        socketcan_log.error("Could not set local loopback flag")
    assert [r.getMessage() for r in caplog.records if r.name == SOCKETCAN_LOGGER] == [
        "Could not set local loopback flag"]


def test_a_link_down_keeps_the_socket_which_receives_again_once_the_link_is_up() -> None:
    # a fresh socket on a down interface would only report ENETDOWN again
    down = can.CanOperationError("Error receiving: Network is down", errno.ENETDOWN)
    first = FakeBus("old", 2, down, after=3)
    opener = Opener(0, FakeBus("unused", 0))
    link, got, events = run_link(first, opener, 5)
    link.stop()
    assert got == [b"old"] * 5
    assert [kind for kind, _ in events] == ["can_error", "can_recovered"]
    assert opener.calls == 0 and link.reopens == 0 and link.bus is first


def test_frames_queued_before_the_link_went_down_do_not_end_the_outage() -> None:
    down = can.CanOperationError("Error receiving: Network is down", errno.ENETDOWN)
    # the backlog comes straight after the error, with no quiet receive in between
    first = FakeBus("old", 1, down, after=3, quiet=False)
    link, got, events = run_link(first, None, 4)
    link.stop()
    assert got == [b"old"] * 4
    assert [kind for kind, _ in events] == ["can_error"]


def test_one_outage_is_reported_once_however_often_it_fails() -> None:
    gone = can.CanOperationError("No such device", errno.ENODEV)
    down = can.CanOperationError("Network is down", errno.ENETDOWN)
    # the fresh bus is on an interface still down: ENETDOWN, then frames
    first, fresh = FakeBus("old", 1, gone), FakeBus("new", 0, down, after=2)
    link, got, events = run_link(first, Opener(3, fresh), 3)
    link.stop()
    assert got == [b"old", b"new", b"new"]
    assert [kind for kind, _ in events] == ["can_error", "can_reopen_failed", "can_reopened",
                                            "can_recovered"]
    assert events[2][1][0] == 4


def test_a_receive_counts_as_looked_only_once_its_frame_is_handed_on() -> None:
    """Whoever reads ``polled_s`` and then takes the frames handed on has every frame the
    thread had received by that time: the daemon gives up on an epoch's frames by it."""
    ticks = iter(range(1, 100))
    seen: list[float] = []
    frames: queue.Queue[float] = queue.Queue()

    def on_frame(msg: can.Message) -> None:
        seen.append(link.polled_s)
        frames.put(link.polled_s)

    link = CanLink(FakeBus("a", 3, quiet=False), None, on_frame, lambda kind, item: None, FAST,
                   now=lambda: float(next(ticks)))
    link.start()
    for _ in range(3):
        frames.get(timeout=TIMEOUT_S)
    link.stop()
    # each receive looks at 1, 2, 3 on the clock; during a frame's hand-on the link still
    # says it last looked at the receive before
    assert seen == [-math.inf, 1.0, 2.0]
    assert link.polled_s >= 3.0


def test_sends_go_to_the_current_bus() -> None:
    first = FakeBus("old", 1, can.CanOperationError("bus gone"))
    fresh = FakeBus("new", 1)
    link, _, _ = run_link(first, Opener(0, fresh), 2)
    msg = can.Message(arbitration_id=0x5A1, data=b"\x01")
    link.send(msg)
    link.stop()
    assert fresh.sent == [msg] and first.sent == []


def test_the_callers_bus_is_left_to_the_caller_when_nothing_failed() -> None:
    first = FakeBus("old", 1)
    link, _, events = run_link(first, Opener(0, FakeBus("unused", 0)), 1)
    link.stop()
    assert events == [] and not first.closed.is_set()


def test_without_a_factory_the_same_bus_is_retried() -> None:
    first = FakeBus("old", 1, can.CanOperationError("bus gone", errno.ENODEV), after=1)
    link, got, events = run_link(first, None, 2)
    link.stop()
    assert got == [b"old", b"old"]
    assert [kind for kind, _ in events] == ["can_error", "can_recovered"]
    assert not first.closed.is_set()


def test_backoff_doubles_up_to_its_cap() -> None:
    backoff = Backoff(first_s=0.1, max_s=5.0)
    assert [backoff.delay_s(n) for n in (0, 1, 2, 5, 6, 49)] == pytest.approx(
        [0.1, 0.2, 0.4, 3.2, 5.0, 5.0])


def error_frame(class_bits: int, data: bytes = bytes(8)) -> can.Message:
    return can.Message(arbitration_id=class_bits, is_error_frame=True, data=data)


@pytest.mark.parametrize(("msg", "expected"), [
    (error_frame(0x040), ["bus-off"]),
    (error_frame(0x004, bytes([0, 0x10, 0, 0, 0, 0, 0, 0])), ["error-passive"]),
    (error_frame(0x004, bytes([0, 0x20, 0, 0, 0, 0, 0, 0])), ["error-passive"]),
    (error_frame(0x004, bytes([0, 0x40, 0, 0, 0, 0, 0, 0])), ["error-active"]),
    (error_frame(0x100), ["restarted"]),
    (error_frame(0x004 | 0x040, bytes([0, 0x20, 0, 0, 0, 0, 0, 0])), ["bus-off", "error-passive"]),
    (error_frame(0x002), []),  # a lost arbitration says nothing of the controller's state
    (error_frame(0x004, b""), []),
])
def test_error_frames_say_what_state_the_controller_is_in(msg: can.Message,
                                                          expected: list[str]) -> None:
    assert controller_errors(msg) == expected


class SlowBacklogBus(FakeBus):
    """SocketCAN's stamps (the wall clock): frames, the link going down, then its backlog
    handed out slowly (a starved process: each past ``BACKLOG_S``), then a frame sent after."""

    def __init__(self) -> None:
        super().__init__("old", 0, quiet=False)
        before = time.time()
        self.steps: list[float | Exception | None] = [
            before - 0.2, before - 0.1,
            can.CanOperationError("Error receiving: Network is down", errno.ENETDOWN),
            before - 0.05, None, before - 0.04, None, math.nan]
        """A frame's stamp (NaN: now), the error to raise, or None: a long pause first."""

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self.steps:
            return super()._recv_internal(timeout)
        step = self.steps.pop(0)
        if step is None:
            time.sleep(BACKLOG_S + 0.2)
            step = self.steps.pop(0)
        if isinstance(step, Exception):
            raise step
        assert step is not None  # a pause is followed by a frame
        stamp = time.time() if math.isnan(step) else step
        return can.Message(timestamp=stamp, arbitration_id=0x1, data=b"old"), False


def test_a_backlog_drained_slowly_does_not_end_the_outage_a_frame_stamped_after_it_does() -> None:
    link, got, events = run_link(SlowBacklogBus(), None, 5)
    link.stop()
    assert len(got) == 5
    # two backlog frames came more than BACKLOG_S after the error; only the new one ended it
    assert [kind for kind, _ in events] == ["can_error", "can_recovered"]
    assert events[1][1] > 2 * BACKLOG_S
