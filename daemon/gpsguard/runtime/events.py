"""From verdicts to the daemon's outward state: alarm onsets and clears, and the STATUS state.

An alarm is the verdict's ``alarm``: the per-epoch judgement, or the monitor's latched
alarm (``MonitorConfig.consistency``), which stays until the GPS agrees with the
dead-reckoned track again; the clear carries the monitor's reason.
"""

from __future__ import annotations

from dataclasses import dataclass

from gpsguard.core.detector import AttackType
from gpsguard.core.monitor import Verdict
from gpsguard.frames import DaemonState

CALM_AGAIN = "the GPS agrees with the vehicle's motion again"
"""The clear reason of an alarm that was not latched (the per-epoch alarm hold ran out)."""


@dataclass
class Event:
    """One alarm, from onset to clear."""

    event_id: str
    attack: AttackType
    onset_s: float
    max_score: float
    epochs: int = 1
    clear_reason: str | None = None
    """Why the alarm cleared (set on the clear transition)."""


class StateTracker:
    """Keeps the current state and turns verdicts into onset/clear transitions."""

    def __init__(self, gps_stale_s: float) -> None:
        self.gps_stale_s = gps_stale_s
        self.state = DaemonState.STARTING
        self.event: Event | None = None
        self.last_fix_s: float | None = None
        self.started_s: float | None = None
        self.can_stale = False
        self.link_lost_s: float | None = None

    def on_fix(self, t_s: float) -> None:
        """A fix with a position arrived (fix time ``t_s``), judged or not yet: an epoch that
        waits for its CAN frames is still a fix the GPS gave."""
        # a fix from before the link was lost is not a fix now
        if self.link_lost_s is None or t_s > self.link_lost_s:
            self.last_fix_s = t_s
        self._refresh(t_s)

    def on_epoch(self, t_s: float, can_stale: bool) -> None:
        """An epoch was judged; ``can_stale``: without CAN frames up to its time."""
        self.can_stale = can_stale
        self._refresh(t_s)

    def on_verdict(self, verdict: Verdict, new_event_id: str) -> tuple[str, Event] | None:
        """Returns ("onset" | "clear", event) on a transition."""
        transition = None
        if verdict.alarm and self.event is None:
            self.event = Event(new_event_id, verdict.alarm_attack, verdict.t_s, verdict.score)
            transition = ("onset", self.event)
        elif verdict.alarm and self.event is not None:
            # a latched alarm's type can be refined once the per-epoch checks see its shape
            self.event.attack = verdict.alarm_attack
            self.event.max_score = max(self.event.max_score, verdict.score)
            self.event.epochs += 1
        elif not verdict.alarm and self.event is not None:
            self.event.clear_reason = verdict.cleared or CALM_AGAIN
            transition = ("clear", self.event)
            self.event = None
        self._refresh(verdict.t_s)
        return transition

    def gps_link_lost(self, now_s: float) -> None:
        """The GPS device or gpsd went away: GPS unavailable from now, not only once it is stale."""
        self.link_lost_s = now_s
        self.last_fix_s = None
        self._refresh(now_s)

    def tick(self, now_s: float) -> None:
        self._refresh(now_s)

    def gps_fix(self, now_s: float) -> bool:
        """Is there a valid fix no older than the GPS staleness timeout?"""
        return self.last_fix_s is not None and now_s - self.last_fix_s <= self.gps_stale_s

    def _refresh(self, now_s: float) -> None:
        if self.started_s is None:
            self.started_s = now_s
        if self.event is not None:
            self.state = DaemonState.SPOOFING
        elif self.can_stale:
            self.state = DaemonState.CAN_STALE
        elif self.gps_fix(now_s):
            self.state = DaemonState.OK
        elif (self.last_fix_s is None and self.link_lost_s is None
              and now_s - self.started_s <= self.gps_stale_s):
            self.state = DaemonState.STARTING
        else:
            self.state = DaemonState.GPS_UNAVAILABLE
