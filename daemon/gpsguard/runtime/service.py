"""The daemon shell: open the endpoints, then loop receive → core → publish.

Two small reader threads (python-can's Notifier for the bus, one for the serial port)
put what they receive, stamped with the daemon clock, on one bounded queue; the main
loop owns everything else — the pipeline, the frames it sends, the fault log — so no
state is shared between threads. Periodic work (STATUS at 1 Hz, ALERT at ``alert_rate_hz``
while an alarm is active, the NMEA epoch timeout, freeze-frame writing, the systemd
watchdog) runs from absolute deadlines on the daemon clock.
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
from gpsguard.frames import FrameCodec
from gpsguard.nmea import GpsEpoch, NmeaReader
from gpsguard.runtime.can_input import CanDecoder
from gpsguard.runtime.clock import Clock
from gpsguard.runtime.events import Event, StateTracker
from gpsguard.runtime.notify import SystemdNotifier
from gpsguard.runtime.pipeline import EpochResult, LivePipeline, PlacedEpoch
from gpsguard.runtime.state import AdaptiveState, StateStore
from gpsguard.runtime.timebase import OffsetTracker

log = logging.getLogger("gpsguard")

QUEUE_LIMIT = 10_000
CAN_WAIT_S = 0.25
"""How long a GPS epoch waits for CAN frames up to its time before it goes on without."""


class SerialPort(Protocol):
    def read(self, size: int = 1) -> bytes: ...

    @property
    def in_waiting(self) -> int: ...


class Recorder(Protocol):
    """The fault log side of the daemon (``gpsguard.faultlog``), as the loop uses it."""

    def on_can(self, msg: can.Message, t_s: float) -> None: ...

    def on_nmea(self, lines: tuple[str, ...], t_s: float) -> None: ...

    def onset(self, event: Event, verdict: Verdict, context: dict[str, Any]) -> None: ...

    def clear(self, event: Event, verdict: Verdict, context: dict[str, Any]) -> None: ...

    def sample(self, event: Event, verdict: Verdict) -> None: ...

    def poll(self, now_s: float) -> None: ...

    def close(self) -> None: ...


@dataclass
class Counters:
    dropped: int = 0
    """Inputs dropped because the queue was full."""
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

    def __init__(self, bus: can.BusABC, serial: SerialPort, pipeline: LivePipeline,
                 decoder: CanDecoder, codec: FrameCodec, recorder: Recorder, clock: Clock,
                 notifier: SystemdNotifier, gps_stale_s: float, schedule: Schedule,
                 event_ids: Callable[[], str], state_store: StateStore | None = None) -> None:
        self.bus = bus
        self.serial = serial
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
        self._queue: queue.Queue[tuple[str, Any, float]] = queue.Queue(QUEUE_LIMIT)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._notifier: can.Notifier | None = None

    # ---- inputs (reader threads) -------------------------------------------------------
    def _put(self, kind: str, item: Any) -> None:
        try:
            self._queue.put_nowait((kind, item, self.clock.monotonic()))
        except queue.Full:
            self.counters.dropped += 1

    def on_message_received(self, msg: can.Message) -> None:
        self._put("can", msg)

    def on_can_error(self, exc: Exception) -> None:
        """The receive thread hit a bus error (link down, bus-off): report it, keep trying."""
        self._put("can_error", exc)
        self._stop.wait(0.2)  # no busy loop while the link stays down

    def _read_serial(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.serial.read(max(1, self.serial.in_waiting))
            except Exception as exc:  # a vanished device raises SerialException or OSError
                self._put("serial_error", exc)
                return
            if data:
                self._put("nmea", data)

    # ---- the loop ----------------------------------------------------------------------
    def stop(self) -> None:
        self._stop.set()

    def run(self) -> int:
        """Run until ``stop()``; returns the exit status."""
        self._notifier = can.Notifier(self.bus, [_BusListener(self)], timeout=0.1)
        serial_thread = threading.Thread(target=self._read_serial, name="gps-serial", daemon=True)
        serial_thread.start()
        self._threads.append(serial_thread)
        self._restore_state()
        self.notifier.notify("READY=1")
        log.info("gpsguard running")
        now = self.clock.monotonic()
        deadlines = {"status": now, "alert": now, "flush": now, "watchdog": now,
                     "state": now + self.schedule.state_period_s}
        try:
            while not self._stop.is_set():
                now = self.clock.monotonic()
                self._periodic(now, deadlines)
                wait_s = max(0.0, min(deadlines.values()) - self.clock.monotonic())
                try:
                    kind, item, t_s = self._queue.get(timeout=wait_s / self.clock.rate)
                except queue.Empty:
                    continue
                self._handle(kind, item, t_s)
        finally:
            self.notifier.notify("STOPPING=1")
            self._notifier.stop()
            self._save_state()
            self.recorder.close()
        return 0

    def _handle(self, kind: str, item: Any, t_s: float) -> None:
        if kind == "can":
            self._on_can(item, t_s)
        elif kind == "nmea":
            for epoch in self.nmea.feed(item, t_s):
                self._on_epoch(epoch)
        elif kind == "can_error":
            self.counters.extra["can_errors"] = self.counters.extra.get("can_errors", 0) + 1
            if not self._can_failing:
                log.error("CAN receive failed: %s; retrying", item)
                self._can_failing = True
        elif kind == "serial_error":
            log.error("GPS serial port failed: %s", item)
            self.counters.extra["serial_errors"] = self.counters.extra.get("serial_errors", 0) + 1

    def _on_can(self, msg: can.Message, receipt_s: float) -> None:
        if self._can_failing:
            log.warning("CAN receive recovered")
            self._can_failing = False
        t_s = self.can_time.update(msg.timestamp, receipt_s)
        self.recorder.on_can(msg, t_s)
        for sample in self.decoder.decode(msg):
            if sample.kind == "speed":
                self.pipeline.on_speed(t_s, sample.value)
            else:
                self.pipeline.on_yaw_rate(t_s, sample.value)
        if self._waiting:
            self._process_ready(receipt_s)

    def _on_epoch(self, epoch: GpsEpoch) -> None:
        self.recorder.on_nmea(epoch.raw_lines, epoch.receive_s)
        self._waiting.append(self.pipeline.place(epoch))
        self._process_ready(self.clock.monotonic())

    def _process_ready(self, now: float) -> None:
        """Epochs whose CAN data has arrived, or that waited long enough, in order."""
        while self._waiting:
            placed = self._waiting[0]
            if not self.pipeline.can_ready(placed) and now - placed.t_s < CAN_WAIT_S:
                return
            self._waiting.popleft()
            self._process(placed)

    def _process(self, placed: PlacedEpoch) -> None:
        epoch = placed.epoch
        result = self.pipeline.process(placed)
        if result is None:
            return
        self.states.on_epoch(result.t_s, result.gps_valid, result.can_stale)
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
            self._send(self._alert(verdict, active=True))
            self.recorder.onset(event, verdict, context)
        else:
            log.warning("spoofing cleared %s after %.1f s: %s", event.event_id,
                        verdict.t_s - event.onset_s, event.clear_reason)
            self._send(self._alert(verdict, active=False))
            self.recorder.clear(event, verdict, context)

    def _periodic(self, now: float, deadlines: dict[str, float]) -> None:
        s = self.schedule
        if now >= deadlines["flush"]:
            for epoch in self.nmea.flush(now):
                self._on_epoch(epoch)
            self._process_ready(now)
            self.recorder.poll(now)
            deadlines["flush"] = _next(deadlines["flush"], s.nmea_flush_s, now, self.counters)
        if now >= deadlines["alert"]:
            if self.states.event is not None and self.last_verdict is not None:
                self._send(self._alert(self.last_verdict, active=True))
            deadlines["alert"] = _next(deadlines["alert"], s.alert_period_s, now, self.counters)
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
            deadlines["watchdog"] = now + 3600.0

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
        return self.codec.status(self.states.state, self.nmea.stats.bad_sentences,
                                 self.decoder.bad_total, self.counters.dropped,
                                 self.states.gps_fix(self.clock.monotonic()),
                                 self.states.event is not None)

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            self.counters.extra["send_errors"] = self.counters.extra.get("send_errors", 0) + 1
            log.error("cannot send %s: %s", hex(msg.arbitration_id), exc)


class _BusListener(can.Listener):
    """python-can Listener for the Notifier: frames and errors go to the daemon's queue."""

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon

    def on_message_received(self, msg: can.Message) -> None:
        self.daemon.on_message_received(msg)

    def on_error(self, exc: Exception) -> None:
        self.daemon.on_can_error(exc)


def _next(deadline: float, period: float, now: float, counters: Counters) -> float:
    """Next absolute deadline; a loop that fell more than a period behind skips ahead."""
    deadline += period
    if deadline < now:
        counters.lag += 1
        deadline = now + period
    return deadline
