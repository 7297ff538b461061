"""The CAN-wait gate: GPS epochs wait, in order, for the CAN frames up to their time.

An epoch is judged once its speed and yaw-rate frames have arrived (``can_ready``), or once
it has waited long enough — and how long is enough depends on whether the CAN receiver is
keeping up. Times are daemon-clock seconds, given by the caller; the gate reads no clock.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

from gpsguard.runtime.pipeline import PlacedEpoch

CAN_WAIT_S = 0.25
"""How long a GPS epoch waits for CAN frames up to its time before it goes on without."""
CAN_BEHIND_MAX_S = 2.0
"""The most an epoch waits on top of ``CAN_WAIT_S`` while the CAN receiver is behind. A
starved process (an overloaded gateway) takes frames from the socket late, or not at all
for a while: the bus is not quiet then, the receiver is. So an epoch waits ``CAN_WAIT_S``
plus how late the newest frame was taken, and then goes on without its frames only once
the receive thread has looked at the bus since (``CanLink.polled_s``). A bus that really
stopped is still called stale, this much later at most."""
CAN_RECHECK_S = 0.05
"""While a waiting epoch's time is up but the receive thread has not looked at the bus
since: how often the loop checks again."""


class CanGate:
    """Epochs waiting for their CAN frames; ``release`` hands on those that may go ahead."""

    def __init__(self, can_ready: Callable[[PlacedEpoch], bool]) -> None:
        self.can_ready = can_ready
        self.waiting: deque[PlacedEpoch] = deque()
        self.behind_s = 0.0
        """How long after its stamp the newest frame was taken from the socket."""
        self.polled_s = -math.inf
        """``CanLink.polled_s`` as it was when the inbox was last taken: every frame the
        receive thread had by then has been taken too (read later, it may not have been)."""
        self.failing = False
        """The receiver has said the bus is gone: epochs wait only ``CAN_WAIT_S``."""

    def __len__(self) -> int:
        return len(self.waiting)

    def add(self, placed: PlacedEpoch) -> None:
        self.waiting.append(placed)

    def on_frame(self, receipt_s: float, t_s: float) -> None:
        """A frame stamped ``t_s`` was taken from the socket at ``receipt_s``."""
        self.behind_s = max(0.0, receipt_s - t_s)

    def release(self, now_s: float) -> list[PlacedEpoch]:
        """The epochs at the head whose CAN data has arrived, or that waited long enough."""
        ready = []
        while self.waiting:
            placed = self.waiting[0]
            if not self.can_ready(placed) and not self._given_up(placed, now_s):
                break
            ready.append(self.waiting.popleft())
        return ready

    def wake_s(self, now_s: float) -> float:
        """When the head epoch's wait is next to be checked (inf while none waits)."""
        if not self.waiting:
            return math.inf
        due = self.waiting[0].t_s + self._wait_s()
        return due if due > now_s else now_s + CAN_RECHECK_S

    def _wait_s(self) -> float:
        """How long an epoch waits for its CAN frames now: longer while the receiver is behind."""
        return CAN_WAIT_S + min(self.behind_s, CAN_BEHIND_MAX_S)

    def _given_up(self, placed: PlacedEpoch, now_s: float) -> bool:
        """Whether an epoch still without its CAN frames goes on without them (see
        ``CAN_BEHIND_MAX_S``)."""
        waited = now_s - placed.t_s
        if waited >= CAN_WAIT_S + CAN_BEHIND_MAX_S or (self.failing and waited >= CAN_WAIT_S):
            return True  # waited the longest, or the receiver has said the bus is gone
        return waited >= self._wait_s() and self.polled_s >= placed.t_s + CAN_WAIT_S
