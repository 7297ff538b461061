"""The daemon shell: open the endpoints, then loop receive → core → publish.

Two small reader threads (``can_link.CanLink`` for the bus, which also reopens it after
a receive error, and one for the GPS source) hand what they receive, stamped with the
daemon clock, to the main loop, which owns everything else — the pipeline, the frames it
sends, the fault log — so no state is shared between threads. NMEA bytes and errors go on
a bounded queue that wakes the loop. CAN frames go on a bounded inbox that does not: the
loop takes them all before anything else it does, and is woken by a frame only while a GPS
epoch waits for one. So at 100 Hz CAN the loop wakes for the GPS and its deadlines, not for
every frame. Periodic work (STATUS at 1 Hz, ALERT at ``alert_rate_hz`` while an alarm is
active, the NMEA epoch timeout while an epoch is open, freeze-frame writing, the systemd
watchdog, saving the adaptive state) runs from absolute deadlines on the daemon clock.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import can

from gpsguard.core.monitor import Verdict
from gpsguard.faultlog import utc_iso
from gpsguard.frames import DaemonState, FrameCodec
from gpsguard.nmea import GpsEpoch, NmeaReader
from gpsguard.runtime.can_input import CanDecoder
from gpsguard.runtime.can_link import CanLink, controller_errors
from gpsguard.runtime.clock import Clock
from gpsguard.runtime.events import Event, StateTracker
from gpsguard.runtime.gps_source import GpsSource
from gpsguard.runtime.notify import SystemdNotifier
from gpsguard.runtime.pipeline import EpochResult, LivePipeline, PlacedEpoch
from gpsguard.runtime.state import AdaptiveState, StateStore
from gpsguard.runtime.timebase import OffsetTracker

log = logging.getLogger("gpsguard")

QUEUE_LIMIT = 10_000
"""Most items waiting in the queue (NMEA reads, errors), and most CAN frames in the inbox."""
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
CAN_DRAIN_S = 0.25
"""The longest the inbox goes untaken while no GPS epoch arrives (a GPS outage)."""


class Recorder(Protocol):
    """The fault log side of the daemon (``gpsguard.faultlog``), as the loop uses it."""

    def on_can(self, msg: can.Message, t_s: float) -> None: ...

    def on_nmea(self, lines: tuple[str, ...], t_s: float) -> None: ...

    def onset(self, event: Event, verdict: Verdict, context: dict[str, Any]) -> None: ...

    def clear(self, event: Event, verdict: Verdict, context: dict[str, Any]) -> None: ...

    def sample(self, event: Event, verdict: Verdict) -> None: ...

    def poll(self, now_s: float) -> None: ...

    def close(self) -> None: ...

    @property
    def lost(self) -> int:
        """Records and freeze frames that could not be written so far (disk full)."""
        ...


@dataclass
class Counters:
    dropped: int = 0
    """NMEA reads and errors dropped because the queue was full."""
    can_dropped: int = 0
    """CAN frames dropped because the inbox was full (counted by the Notifier thread only)."""
    lag: int = 0
    """Periodic deadlines missed by more than one period."""
    extra: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class Schedule:
    status_period_s: float = 1.0
    alert_period_s: float = 0.1
    watchdog_period_s: float | None = None
    nmea_flush_s: float = 0.05
    state_period_s: float = 60.0
    """How often the adaptive state is saved (a restart loses at most this much learning)."""


class Daemon:
    """One running gpsguard: inputs in, alerts and status out, every event logged."""

    def __init__(self, bus: can.BusABC, gps: GpsSource, pipeline: LivePipeline,
                 decoder: CanDecoder, codec: FrameCodec, recorder: Recorder, clock: Clock,
                 notifier: SystemdNotifier, gps_stale_s: float, schedule: Schedule,
                 event_ids: Callable[[], str], state_store: StateStore | None = None,
                 reopen_bus: Callable[[], can.BusABC] | None = None) -> None:
        self.link = CanLink(bus, reopen_bus, self.on_message_received, self._put,
                            now=clock.monotonic)
        self.gps = gps
        self.pipeline = pipeline
        self.decoder = decoder
        self.codec = codec
        self.recorder = recorder
        self.clock = clock
        self.notifier = notifier
        self.schedule = schedule
        self.event_ids = event_ids
        self.state_store = state_store
        self.nmea = NmeaReader()
        self.states = StateTracker(gps_stale_s)
        self.counters = Counters()
        self.can_time = OffsetTracker()
        self.last_verdict: Verdict | None = None
        self._waiting: deque[PlacedEpoch] = deque()
        self._can_failing = False
        self._gps_restart = False
        self._send_failing = False
        self._controller = "error-active"
        self._reported = DaemonState.STARTING
        self._onset_wall_s: float | None = None
        self._queue: queue.Queue[tuple[str, Any, float]] = queue.Queue(QUEUE_LIMIT)
        self._inbox: deque[tuple[can.Message, float]] = deque()
        self._can_behind_s = 0.0
        """How long after its stamp the newest frame was taken from the socket."""
        self._can_polled_s = -math.inf
        """``CanLink.polled_s`` as it was when the inbox was last taken: every frame the
        receive thread had by then has been taken too (read later, it may not have been)."""
        self._want_can = False
        """Set by the loop while an epoch waits for CAN: then a frame wakes it."""
        self._deadlines: dict[str, float] = dict.fromkeys(
            ("status", "alert", "flush", "watchdog", "state", "drain"), math.inf)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._logged_bad: set[str] = set()

    # ---- inputs (reader threads) -------------------------------------------------------
    def _put(self, kind: str, item: Any) -> None:
        try:
            self._queue.put_nowait((kind, item, self.clock.monotonic()))
        except queue.Full:
            self.counters.dropped += 1

    def on_message_received(self, msg: can.Message) -> None:
        if len(self._inbox) >= QUEUE_LIMIT:
            self.counters.can_dropped += 1
            return
        self._inbox.append((msg, self.clock.monotonic()))
        if self._want_can:
            self._put("can_wake", None)

    def _read_gps(self) -> None:
        """The GPS reader thread: the source reopens a lost link itself; link changes are queued
        in order with the bytes, so the main loop sees exactly where the stream was cut."""
        try:
            self.gps.run(self._stop, lambda data: self._put("nmea", data),
                         lambda up: self._put("gps_link", up))
        except Exception as exc:  # a bug, not a lost device (those the source handles): say so
            self._put("gps_error", exc)

    # ---- the loop ----------------------------------------------------------------------
    def stop(self) -> None:
        self._stop.set()

    def run(self) -> int:
        """Run until ``stop()``; returns the exit status."""
        self.link.start()
        self._threads.append(self.link.thread)
        gps_thread = threading.Thread(target=self._read_gps, name="gps-reader", daemon=True)
        gps_thread.start()
        self._threads.append(gps_thread)
        self._restore_state()
        self.notifier.status(status_text(self.states.state, None, None), ready=True)
        log.info("gpsguard running")
        now = self.clock.monotonic()
        self._deadlines = {"status": now, "alert": math.inf, "flush": now, "watchdog": now,
                           "state": now + self.schedule.state_period_s, "drain": now}
        try:
            while not self._stop.is_set():
                now = self.clock.monotonic()
                self._take_can()
                self._periodic(now)
                # from here on a frame wakes the loop if an epoch waits; the frames that came
                # before the flag was set are taken now, so none can be missed
                self._want_can = bool(self._waiting)
                if self._want_can:
                    self._take_can()
                    self._process_ready(self.clock.monotonic())
                    self._want_can = bool(self._waiting)
                wait_s = max(0.0, self._next_wake() - self.clock.monotonic())
                try:
                    kind, item, t_s = self._queue.get(timeout=wait_s / self.clock.rate)
                except queue.Empty:
                    continue
                self._take_can()
                self._handle(kind, item, t_s)
        finally:
            self.notifier.notify("STOPPING=1")
            self.link.stop()
            for thread in self._threads:  # the GPS reader closes its link within one read timeout
                thread.join(timeout=2.0)
            self._save_state()
            self.recorder.close()
        return 0

    def _next_wake(self) -> float:
        wake = min(self._deadlines.values())
        if self._waiting:
            due = self._waiting[0].t_s + self._can_wait_s()
            now = self.clock.monotonic()
            wake = min(wake, due if due > now else now + CAN_RECHECK_S)
        return wake

    def _can_wait_s(self) -> float:
        """How long an epoch waits for its CAN frames now: longer while the receiver is behind."""
        return CAN_WAIT_S + min(self._can_behind_s, CAN_BEHIND_MAX_S)

    def _can_given_up(self, placed: PlacedEpoch, now: float) -> bool:
        """Whether an epoch still without its CAN frames goes on without them (see
        ``CAN_BEHIND_MAX_S``)."""
        waited = now - placed.t_s
        if waited >= CAN_WAIT_S + CAN_BEHIND_MAX_S or (self._can_failing and waited >= CAN_WAIT_S):
            return True  # waited the longest, or the receiver has said the bus is gone
        return waited >= self._can_wait_s() and self._can_polled_s >= placed.t_s + CAN_WAIT_S

    def _take_can(self) -> None:
        """Every frame the Notifier has received so far, in order of arrival."""
        self._can_polled_s = self.link.polled_s
        inbox = self._inbox
        while inbox:
            msg, receipt_s = inbox.popleft()
            self._on_can(msg, receipt_s)

    def _handle(self, kind: str, item: Any, t_s: float) -> None:
        if kind == "can_wake":
            if self._waiting:
                self._process_ready(self.clock.monotonic())
        elif kind == "nmea":
            for epoch in self.nmea.feed(item, t_s):
                self._on_epoch(epoch)
            if self.nmea.epoch_open and self._deadlines["flush"] == math.inf:
                self._deadlines["flush"] = t_s + self.schedule.nmea_flush_s
            if self._bad_input_unlogged():
                self._log_bad_input()
        elif kind == "can_error":
            self._count("can_errors")
            if not self._can_failing:
                log.error("CAN receive failed: %s; waiting for the bus to come back", item)
                self._can_failing = True
        elif kind == "can_recovered":
            log.warning("CAN receive recovered after %.1f s", item)
            self._can_failing = False
        elif kind == "can_reopen_failed":
            log.warning("CAN bus could not be reopened: %s; retrying every %g s at most",
                        item, self.link.backoff.max_s)
        elif kind == "can_reopened":
            self._count("can_reopens")
            attempts, outage_s = item
            log.warning("CAN bus reopened (attempt %d, %.1f s after the error)", attempts,
                        outage_s)
        elif kind == "gps_link":
            self._on_gps_link(item, t_s)
        elif kind == "gps_error":
            log.error("GPS reader stopped: %r", item)
            self._count("gps_errors")

    def _on_gps_link(self, up: bool, t_s: float) -> None:
        """The GPS link went down or came back (``t_s``: when the reader thread noticed)."""
        if up:
            return
        self._count("gps_link_lost")
        for epoch in self.nmea.link_lost():
            self._on_epoch(epoch)
        self._gps_restart = True
        self.states.gps_link_lost(t_s)

    def _on_can(self, msg: can.Message, receipt_s: float) -> None:
        if msg.is_error_frame:
            self._on_error_frame(msg)
        t_s = self.can_time.update(msg.timestamp, receipt_s)
        self._can_behind_s = max(0.0, receipt_s - t_s)
        self.recorder.on_can(msg, t_s)
        samples = self.decoder.decode(msg)
        if not samples and self._bad_input_unlogged():
            self._log_bad_input()
        for sample in samples:
            if sample.kind == "speed":
                self.pipeline.on_speed(t_s, sample.value)
            else:
                self.pipeline.on_yaw_rate(t_s, sample.value)
        if self._waiting:
            self._process_ready(receipt_s)

    def _bad_input_unlogged(self) -> bool:
        return len(self.nmea.stats.examples) + len(self.decoder.examples) > len(self._logged_bad)

    def _log_bad_input(self) -> None:
        """Log the first bad NMEA sentence and the first dropped CAN frame of each kind, once;
        the rest are only counted (STATUS BAD_NMEA / BAD_CAN). %r keeps the text on one line."""
        for source, examples in (("NMEA sentence", self.nmea.stats.examples),
                                 ("CAN frame", self.decoder.examples)):
            for kind, example in examples.items():
                if f"{source}:{kind}" not in self._logged_bad:
                    self._logged_bad.add(f"{source}:{kind}")
                    log.warning("bad %s (%s), dropped; further ones are only counted: %r",
                                source, kind, example)

    def _on_error_frame(self, msg: can.Message) -> None:
        """Controller state from error frames: counted, logged on each change of state."""
        for kind in controller_errors(msg):
            self._count(f"can_{kind}".replace("-", "_"))
            state = "error-active" if kind == "restarted" else kind
            if state == self._controller:
                continue
            self._controller = state
            if state == "bus-off":
                log.error("CAN controller bus-off: no frames until it restarts (restart-ms)")
            elif state == "error-passive":
                log.warning("CAN controller error-passive")
            else:
                log.warning("CAN controller error-active again (%s)", kind)

    def _count(self, name: str) -> None:
        self.counters.extra[name] = self.counters.extra.get(name, 0) + 1

    def _on_epoch(self, epoch: GpsEpoch) -> None:
        self.recorder.on_nmea(epoch.raw_lines, epoch.receive_s)
        placed = self.pipeline.place(epoch, after_link_loss=self._gps_restart)
        if epoch.has_position and not placed.dropped:
            # the GPS has a fix now, even while the epoch waits for its CAN frames
            self.states.on_fix(placed.t_s)
        self._waiting.append(placed)
        self._gps_restart = False
        self._process_ready(self.clock.monotonic())

    def _process_ready(self, now: float) -> None:
        """Epochs whose CAN data has arrived, or that waited long enough, in order."""
        while self._waiting:
            placed = self._waiting[0]
            if not self.pipeline.can_ready(placed) and not self._can_given_up(placed, now):
                return
            self._waiting.popleft()
            self._process(placed)

    def _process(self, placed: PlacedEpoch) -> None:
        epoch = placed.epoch
        result = self.pipeline.process(placed)
        if result is None:
            return
        self.states.on_epoch(result.t_s, result.can_stale)
        if result.verdict is not None:
            self._on_verdict(result, result.verdict, epoch)

    def _on_verdict(self, result: EpochResult, verdict: Verdict, epoch: GpsEpoch) -> None:
        self.last_verdict = verdict
        transition = self.states.on_verdict(verdict, self.event_ids())
        context = {"gps": epoch, "t_s": result.t_s}
        if transition is None:
            if self.states.event is not None:
                self.recorder.sample(self.states.event, verdict)
            return
        kind, event = transition
        if kind == "onset":
            log.warning("spoofing onset %s: %s, displacement error %.2f m, score %.1f, "
                        "consistency %.1f", event.event_id, event.attack.label,
                        verdict.displacement_error_m, verdict.score, verdict.consistency_score)
            self._onset_wall_s = self.clock.wall()
            self._send(self._alert(verdict, active=True))
            self._deadlines["alert"] = self.clock.monotonic() + self.schedule.alert_period_s
            self.recorder.onset(event, verdict, context)
        else:
            log.warning("spoofing cleared %s after %.1f s: %s", event.event_id,
                        verdict.t_s - event.onset_s, event.clear_reason)
            self._send(self._alert(verdict, active=False))
            self.recorder.clear(event, verdict, context)

    def _periodic(self, now: float) -> None:
        s, deadlines = self.schedule, self._deadlines
        if now >= deadlines["flush"]:
            for epoch in self.nmea.flush(now):
                self._on_epoch(epoch)
            self._process_ready(now)
            # the epoch timeout matters only while an epoch is open
            deadlines["flush"] = (_next(deadlines["flush"], s.nmea_flush_s, now, self.counters)
                                  if self.nmea.epoch_open else math.inf)
        if now >= deadlines["drain"]:
            self.recorder.poll(now)
            deadlines["drain"] = _next(deadlines["drain"], CAN_DRAIN_S, now, self.counters)
        if now >= deadlines["alert"]:
            if self.states.event is not None and self.last_verdict is not None:
                self._send(self._alert(self.last_verdict, active=True))
                deadlines["alert"] = _next(deadlines["alert"], s.alert_period_s, now,
                                           self.counters)
            else:
                deadlines["alert"] = math.inf
        if now >= deadlines["status"]:
            self.states.tick(now)
            self._send(self._status())
            deadlines["status"] = _next(deadlines["status"], s.status_period_s, now, self.counters)
        if now >= deadlines["state"]:
            self._save_state()
            deadlines["state"] = _next(deadlines["state"], s.state_period_s, now, self.counters)
        if s.watchdog_period_s is not None and now >= deadlines["watchdog"]:
            self.notifier.notify("WATCHDOG=1")
            deadlines["watchdog"] = _next(deadlines["watchdog"], s.watchdog_period_s, now,
                                          self.counters)
        elif s.watchdog_period_s is None:
            deadlines["watchdog"] = math.inf

    def _restore_state(self) -> None:
        saved = self.state_store.load() if self.state_store is not None else None
        if saved is not None:
            self.pipeline.monitor.detector.dbscan.restore(saved.n, saved.mu_m, saved.sigma_m)
            log.info("adaptive state restored: n %d, mu %.4f m, sigma %.4f m", saved.n,
                     saved.mu_m, saved.sigma_m)

    def _save_state(self) -> None:
        if self.state_store is not None:
            n, mu, sigma = self.pipeline.monitor.detector.dbscan.state()
            self.state_store.save(AdaptiveState(n, mu, sigma))

    def _alert(self, verdict: Verdict, active: bool) -> can.Message:
        attack = self.states.event.attack if self.states.event is not None else verdict.attack
        # the frame saturates large values itself; a NaN (no estimate) goes out as 0
        disp, speed, eps, score = (v if math.isfinite(v) else 0.0 for v in (
            verdict.displacement_error_m, verdict.speed_error_mps, verdict.epsilon_m, verdict.score))
        return self.codec.alert(attack, disp, speed, eps, score, active)

    def _status(self) -> can.Message:
        if self.states.state != self._reported:
            # one line per change of what STATUS says: visible even while the bus is down
            log.info("state %s -> %s", self._reported.label, self.states.state.label)
            self._reported = self.states.state
        self.notifier.status(status_text(self.states.state, self.states.event, self._onset_wall_s))
        return self.codec.status(self.states.state, self.nmea.stats.bad_sentences,
                                 self.decoder.bad_total,
                                 self.counters.dropped + self.counters.can_dropped,
                                 self.states.gps_fix(self.clock.monotonic()),
                                 self.states.event is not None, self.recorder.lost)

    def _send(self, msg: can.Message) -> None:
        try:
            self.link.send(msg)
        except (can.CanError, OSError) as exc:
            self._count("send_errors")
            if not self._send_failing:  # once per outage: STATUS and ALERT keep trying
                log.error("cannot send %s: %s", hex(msg.arbitration_id), exc)
                self._send_failing = True
            return
        if self._send_failing:
            log.warning("CAN send recovered")
            self._send_failing = False


def status_text(state: DaemonState, event: Event | None, onset_wall_s: float | None) -> str:
    """The state for ``systemctl status``: STATUS's state name, and while spoofing its type and
    since when (UTC, from the wall clock at the onset)."""
    if state is not DaemonState.SPOOFING or event is None:
        return state.label
    since = f" since {utc_iso(onset_wall_s)}" if onset_wall_s is not None else ""
    return f"{state.label}: {event.attack.label}{since}"


def _next(deadline: float, period: float, now: float, counters: Counters) -> float:
    """Next absolute deadline; a loop that fell more than a period behind skips ahead."""
    deadline += period
    if deadline < now:
        counters.lag += 1
        deadline = now + period
    return deadline
