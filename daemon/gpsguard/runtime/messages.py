"""What the reader threads hand the daemon's main loop: typed messages on a bounded mailbox,
and CAN frames in an inbox of their own.

The loop owns all state; the threads only stamp what they received with the daemon clock and
queue it. NMEA bytes, link changes and errors go through the ``Mailbox``, which wakes the
loop. CAN frames go into the ``FrameInbox``, which does not: the loop takes them all before
anything else it does, and a frame wakes it only while ``wake_on_frame`` is set (a GPS epoch
waits for its CAN frames).
"""

from __future__ import annotations

import queue
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import can

QUEUE_LIMIT = 10_000
"""Most messages waiting in the mailbox, and most CAN frames in the inbox."""


@dataclass(frozen=True)
class NmeaRead:
    """Bytes from the GPS link."""

    data: bytes


@dataclass(frozen=True)
class GpsLinkChanged:
    """The GPS link came up or went down (queued in order with the bytes)."""

    up: bool


@dataclass(frozen=True)
class GpsReaderFailed:
    """The GPS reader thread ended on an exception: a bug, not a lost device."""

    error: Exception


@dataclass(frozen=True)
class CanWake:
    """A CAN frame arrived while an epoch waits for one."""


@dataclass(frozen=True)
class CanFailed:
    """A CAN receive failed; the link reopens the bus itself."""

    error: Exception


@dataclass(frozen=True)
class CanRecovered:
    """New frames again, ``after_s`` real seconds after the receive failed."""

    after_s: float


@dataclass(frozen=True)
class CanReopenFailed:
    """The first attempt of an outage to open a fresh bus failed."""

    error: Exception


@dataclass(frozen=True)
class CanReopened:
    attempts: int
    outage_s: float
    """Real seconds from the error to the fresh bus."""


Message = (NmeaRead | GpsLinkChanged | GpsReaderFailed | CanWake | CanFailed | CanRecovered
           | CanReopenFailed | CanReopened)


def can_link_message(kind: str, item: Any) -> Message:
    """The message for one of ``CanLink``'s events (it names them with strings)."""
    if kind == "can_error":
        return CanFailed(item)
    if kind == "can_recovered":
        return CanRecovered(float(item))
    if kind == "can_reopen_failed":
        return CanReopenFailed(item)
    if kind == "can_reopened":
        attempts, outage_s = item
        return CanReopened(int(attempts), float(outage_s))
    raise ValueError(f"unknown CAN link event {kind!r}")


class Mailbox:
    """Messages stamped with the daemon clock as they are put; a full mailbox drops and counts."""

    def __init__(self, now: Callable[[], float], limit: int = QUEUE_LIMIT) -> None:
        self.now = now
        self.dropped = 0
        """Messages dropped because the mailbox was full."""
        self._queue: queue.Queue[tuple[Message, float]] = queue.Queue(limit)

    def put(self, message: Message) -> None:
        try:
            self._queue.put_nowait((message, self.now()))
        except queue.Full:
            self.dropped += 1

    def get(self, timeout_s: float) -> tuple[Message, float] | None:
        """The oldest message and when it was put, or None after ``timeout_s`` real seconds."""
        try:
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def __len__(self) -> int:
        return self._queue.qsize()


class FrameInbox:
    """CAN frames stamped on receipt, taken by the loop in batches, in order of arrival."""

    def __init__(self, now: Callable[[], float], wake: Callable[[], None],
                 limit: int = QUEUE_LIMIT) -> None:
        self.now = now
        self.wake = wake
        self.limit = limit
        self.dropped = 0
        """Frames dropped because the inbox was full (counted by the receive thread only)."""
        self.wake_on_frame = False
        """Set by the loop while an epoch waits for CAN: then a frame wakes it."""
        self._frames: deque[tuple[can.Message, float]] = deque()

    def on_message_received(self, msg: can.Message) -> None:
        """The receive thread's side."""
        if len(self._frames) >= self.limit:
            self.dropped += 1
            return
        self._frames.append((msg, self.now()))
        if self.wake_on_frame:
            self.wake()

    def take(self) -> Iterator[tuple[can.Message, float]]:
        """Every frame received so far, in order of arrival. Those that arrive while this is
        iterated wait for the next take (the loop goes round again at once while any wait):
        a receive thread that hands frames over faster than the loop takes them would
        otherwise keep the loop here, away from its deadlines and its stop (the inbox then
        fills, and drops and counts what does not fit)."""
        frames = self._frames
        for _ in range(len(frames)):
            yield frames.popleft()

    def __len__(self) -> int:
        return len(self._frames)
