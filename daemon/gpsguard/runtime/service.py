"""The daemon shell: open the endpoints, then loop receive → core → publish.

Two small reader threads (``can_link.CanLink`` for the bus, which also reopens it after
a receive error, and one for the GPS source) hand what they receive, stamped with the
daemon clock, to the main loop (``runtime.messages``), which owns everything else — the
pipeline, the frames it sends, the fault log — so no state is shared between threads. The
loop takes every CAN frame before anything else it does, and is woken by a frame only while
a GPS epoch waits for one (``runtime.can_gate``); so at 100 Hz CAN the loop wakes for the GPS
and its deadlines, not for every frame. Periodic work (STATUS at 1 Hz, ALERT at
``alert_rate_hz`` while an alarm is active, the NMEA epoch timeout while an epoch is open,
freeze-frame writing, the systemd watchdog, saving the adaptive state) runs from absolute
deadlines on the daemon clock (``runtime.scheduler``).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import assert_never

import can

from gpsguard.core.alarm import AlarmState
from gpsguard.core.detector import AttackType
from gpsguard.core.monitor import Verdict
from gpsguard.frames import DaemonState, FrameCodec
from gpsguard.nmea import GpsEpoch, NmeaReader
from gpsguard.receiver_watch import NoiseWatch, expected_sigma_m
from gpsguard.runtime.auto_profile import AutoProfile
from gpsguard.runtime.can_gate import CanGate
from gpsguard.runtime.can_input import CanDecoder
from gpsguard.runtime.can_link import CanLink
from gpsguard.runtime.clock import Clock
from gpsguard.runtime.events import StateTracker
from gpsguard.runtime.gps_source import GpsSource
from gpsguard.runtime.input_report import Counters, InputReport
from gpsguard.runtime.messages import (
    CanFailed,
    CanRecovered,
    CanReopened,
    CanReopenFailed,
    CanWake,
    FrameInbox,
    GpsLinkChanged,
    GpsReaderFailed,
    Mailbox,
    Message,
    NmeaRead,
    can_link_message,
)
from gpsguard.runtime.notify import SystemdNotifier, status_text
from gpsguard.runtime.pipeline import EpochResult, LivePipeline, PlacedEpoch
from gpsguard.runtime.publisher import Publisher
from gpsguard.runtime.quantum_watch import QuantumWatch
from gpsguard.runtime.recorder import Recorder
from gpsguard.runtime.scheduler import Schedule, Scheduler
from gpsguard.runtime.state import AdaptiveState, StateStore
from gpsguard.runtime.timebase import OffsetTracker

log = logging.getLogger("gpsguard")

CAN_DRAIN_S = 0.25
"""The longest the inbox goes untaken while no GPS epoch arrives (a GPS outage)."""


class Daemon:
    """One running gpsguard: inputs in, alerts and status out, every event logged."""

    def __init__(self, bus: can.BusABC, gps: GpsSource, pipeline: LivePipeline,
                 decoder: CanDecoder, codec: FrameCodec, recorder: Recorder, clock: Clock,
                 notifier: SystemdNotifier, gps_stale_s: float, schedule: Schedule,
                 event_ids: Callable[[], str], state_store: StateStore | None = None,
                 reopen_bus: Callable[[], can.BusABC] | None = None,
                 profile: AutoProfile | None = None, quantum: QuantumWatch | None = None) -> None:
        self.mailbox = Mailbox(clock.monotonic)
        self.inbox = FrameInbox(clock.monotonic, lambda: self.mailbox.put(CanWake()))
        self.link = CanLink(bus, reopen_bus, self.inbox.on_message_received,
                            lambda kind, item: self.mailbox.put(can_link_message(kind, item)),
                            now=clock.monotonic)
        self.gps = gps
        self.pipeline = pipeline
        self.decoder = decoder
        self.recorder = recorder
        self.clock = clock
        self.notifier = notifier
        self.event_ids = event_ids
        self.state_store = state_store
        self.profile = profile  # detector.profile = "auto": chooses the detector from the first fixes
        self.quantum = quantum  # the receiver's position grid, carried into the error model
        self.nmea = NmeaReader()
        self.states = StateTracker(gps_stale_s)
        self.counters = Counters()
        self.publisher = Publisher(self.link.send, codec, notifier, self.counters.count)
        self.inputs = InputReport(self.nmea.stats, decoder, self.counters.count)
        self.can_time = OffsetTracker()
        self.gate = CanGate(pipeline.can_ready)
        self.last_verdict: Verdict | None = None
        self.noise_watch: NoiseWatch | None = None
        """Is the receiver noisier than the profile in use (made at the first verdict, and
        again when ``auto`` changes the profile)."""
        self.scheduler = Scheduler()
        timer = self.scheduler.timer
        self.status_timer = timer(schedule.status_period_s)
        self.alert_timer = timer(schedule.alert_period_s)
        self.flush_timer = timer(schedule.nmea_flush_s)
        self.state_timer = timer(schedule.state_period_s)
        self.drain_timer = timer(CAN_DRAIN_S)
        self.watchdog_timer = (timer(schedule.watchdog_period_s)
                               if schedule.watchdog_period_s is not None else None)
        self._gps_restart = False
        self._onset_wall_s: float | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def _read_gps(self) -> None:
        """The GPS reader thread: the source reopens a lost link itself; link changes are queued
        in order with the bytes, so the main loop sees exactly where the stream was cut."""
        put = self.mailbox.put
        try:
            self.gps.run(self._stop, lambda data: put(NmeaRead(data)),
                         lambda up: put(GpsLinkChanged(up)))
        except Exception as exc:  # a bug, not a lost device (those the source handles): say so
            put(GpsReaderFailed(exc))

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
        if self.profile is None:
            self._restore_state()  # with auto, once the profile is chosen
        self.notifier.status(status_text(self.states.state, None, None), ready=True)
        log.info("gpsguard running")
        now = self.clock.monotonic()
        for started in (self.status_timer, self.flush_timer, self.watchdog_timer, self.drain_timer):
            if started is not None:
                started.start(now)
        self.state_timer.start(now + self.state_timer.period_s)
        try:
            while not self._stop.is_set():
                self._take_can()
                self._periodic(self.clock.monotonic())
                # from here on a frame wakes the loop if an epoch waits; the frames that came
                # before the flag was set are taken now, so none can be missed
                self.inbox.wake_on_frame = bool(self.gate)
                if self.inbox.wake_on_frame:
                    self._take_can()
                    self._release(self.clock.monotonic())
                    self.inbox.wake_on_frame = bool(self.gate)
                now = self.clock.monotonic()
                wake_s = min(self.scheduler.next_s(), self.gate.wake_s(now))
                # frames left from a take (they came while it ran) are taken at once: no frame
                # wakes the loop unless an epoch waits, so they would sit there unseen
                wait_s = 0.0 if len(self.inbox) else max(0.0, wake_s - now) / self.clock.rate
                got = self.mailbox.get(wait_s)
                if got is not None:
                    self._take_can()
                    self._handle(*got)
        finally:
            self.notifier.notify("STOPPING=1")
            self.link.stop()
            for thread in self._threads:  # the GPS reader closes its link within one read timeout
                thread.join(timeout=2.0)
            self._save_state()
            self.recorder.close()
        return 0

    def _take_can(self) -> None:
        """Every frame the receive thread has handed over so far, in order of arrival; once
        ``stop()`` was called, the rest are left (the daemon is ending)."""
        self.gate.polled_s = self.link.polled_s
        for msg, receipt_s in self.inbox.take():
            self._on_can(msg, receipt_s)
            if self._stop.is_set():
                break

    def _handle(self, message: Message, t_s: float) -> None:
        match message:
            case CanWake():
                self._release(self.clock.monotonic())
            case NmeaRead(data):
                self._on_nmea(data, t_s)
            case GpsLinkChanged(up):
                self._on_gps_link(up, t_s)
            case GpsReaderFailed(error):
                log.error("GPS reader stopped: %r", error)
                self.counters.count("gps_errors")
            case CanFailed(error):
                self.counters.count("can_errors")
                if not self.gate.failing:
                    log.error("CAN receive failed: %s; waiting for the bus to come back", error)
                    self.gate.failing = True
            case CanRecovered(after_s):
                log.warning("CAN receive recovered after %.1f s", after_s)
                self.gate.failing = False
            case CanReopenFailed(error):
                log.warning("CAN bus could not be reopened: %s; retrying every %g s at most",
                            error, self.link.backoff.max_s)
            case CanReopened(attempts, outage_s):
                self.counters.count("can_reopens")
                log.warning("CAN bus reopened (attempt %d, %.1f s after the error)", attempts,
                            outage_s)
            case _:
                assert_never(message)

    def _on_nmea(self, data: bytes, t_s: float) -> None:
        for epoch in self.nmea.feed(data, t_s):
            self._on_epoch(epoch)
        if self.nmea.epoch_open and not self.flush_timer.running:
            self.flush_timer.start(t_s + self.flush_timer.period_s)
        self.inputs.log_new_kinds()

    def _on_gps_link(self, up: bool, t_s: float) -> None:
        """The GPS link went down or came back (``t_s``: when the reader thread noticed)."""
        if up:
            return
        self.counters.count("gps_link_lost")
        for epoch in self.nmea.link_lost():
            self._on_epoch(epoch)
        self._gps_restart = True
        self.states.gps_link_lost(t_s)

    def _on_can(self, msg: can.Message, receipt_s: float) -> None:
        if msg.is_error_frame:
            self.inputs.on_error_frame(msg)
        t_s = self.can_time.update(msg.timestamp, receipt_s)
        self.gate.on_frame(receipt_s, t_s)
        self.recorder.on_can(msg, t_s)
        samples = self.decoder.decode(msg)
        if not samples:
            self.inputs.log_new_kinds()
        for sample in samples:
            if sample.kind == "speed":
                self.pipeline.on_speed(t_s, sample.value)
            else:
                self.pipeline.on_yaw_rate(t_s, sample.value)
        if self.gate:
            self._release(receipt_s)

    def _on_epoch(self, epoch: GpsEpoch) -> None:
        self.recorder.on_nmea(epoch.raw_lines, epoch.receive_s)
        if self.quantum is not None:
            self.quantum.observe(epoch)
        if self.profile is not None and self.profile.pending and not self._choose(self.profile, epoch):
            return
        if self.quantum is not None and self.quantum.holding:
            if epoch.has_position:
                self.states.on_fix(epoch.receive_s)  # a fix, though not judged: STATUS says starting
            return
        placed = self.pipeline.place(epoch, after_link_loss=self._gps_restart)
        if epoch.has_position and not placed.dropped:
            # the GPS has a fix now, even while the epoch waits for its CAN frames
            self.states.on_fix(placed.t_s)
        self.gate.add(placed)
        self._gps_restart = False
        self._release(self.clock.monotonic())

    def _choose(self, profile: AutoProfile, epoch: GpsEpoch) -> bool:
        """Auto: True when this epoch made the choice (it is the first one judged)."""
        if epoch.has_position:
            self.states.on_fix(epoch.receive_s)  # a fix, though not judged: STATUS says starting
        if profile.observe(epoch) is None:
            return False
        self._restore_state()
        return True

    def _release(self, now_s: float) -> None:
        """Judge the epochs whose CAN data has arrived, or that waited long enough, in order."""
        for placed in self.gate.release(now_s):
            self._process(placed)

    def _process(self, placed: PlacedEpoch) -> None:
        result = self.pipeline.process(placed)
        if result is None:
            return
        self.states.on_epoch(result.t_s, result.can_stale)
        if result.verdict is not None:
            self._on_verdict(result, result.verdict, placed.epoch)

    def _on_verdict(self, result: EpochResult, verdict: Verdict, epoch: GpsEpoch) -> None:
        self.last_verdict = verdict
        self._watch_noise(result, verdict)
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
            self._alert(verdict, active=True)
            self.alert_timer.start(self.clock.monotonic() + self.alert_timer.period_s)
            self.recorder.onset(event, verdict, context)
        else:
            log.warning("spoofing cleared %s after %.1f s: %s", event.event_id,
                        verdict.t_s - event.onset_s, event.clear_reason)
            self._alert(verdict, active=False)
            self.recorder.clear(event, verdict, context)

    def _watch_noise(self, result: EpochResult, verdict: Verdict) -> None:
        """Said once when the receiver turns noisier than its profile, once when it is back."""
        expected = expected_sigma_m(self.pipeline.monitor.detector.calibration.reference_noise_m)
        if self.noise_watch is None or self.noise_watch.expected_m != expected:
            self.noise_watch = NoiseWatch(expected)
        # a GPS that a stop alarm holds (driving off while the car stands) is the spoofer's,
        # not the receiver's noise
        report = self.noise_watch.observe(verdict.t_s, verdict.gps_en, result.standstill
                                          and verdict.latched is not AttackType.STOP)
        if report is None:
            return
        if report.noisy:
            log.warning("receiver noisier than its profile: %s; false alarms are likely until a "
                        "profile or a calibration that fits it is used (STATUS RECEIVER_NOISY)",
                        report.text)
        else:
            log.info("receiver noise within its profile again: %s", report.text)

    @property
    def receiver_noisy(self) -> bool:
        return self.noise_watch is not None and self.noise_watch.noisy

    def _periodic(self, now: float) -> None:
        if self.flush_timer.due(now):
            for epoch in self.nmea.flush(now):
                self._on_epoch(epoch)
            self._release(now)
            # the epoch timeout matters only while an epoch is open
            if self.nmea.epoch_open:
                self.flush_timer.advance(now)
            else:
                self.flush_timer.stop()
        if self.drain_timer.due(now):
            self.recorder.poll(now)
            self.drain_timer.advance(now)
        if self.alert_timer.due(now):
            if self.states.event is not None and self.last_verdict is not None:
                self._alert(self.last_verdict, active=True)
                self.alert_timer.advance(now)
            else:
                self.alert_timer.stop()
        if self.status_timer.due(now):
            self.states.tick(now)
            self.publisher.send(self._status())
            self.status_timer.advance(now)
        if self.state_timer.due(now):
            self._save_state()
            self.state_timer.advance(now)
        if self.watchdog_timer is not None and self.watchdog_timer.due(now):
            self.notifier.notify("WATCHDOG=1")
            self.watchdog_timer.advance(now)

    def _restore_state(self) -> None:
        saved = self.state_store.load() if self.state_store is not None else None
        if saved is not None:
            self.pipeline.monitor.detector.dbscan.restore(saved.n, saved.mu_m, saved.sigma_m)
            log.info("adaptive state restored: n %d, mu %.4f m, sigma %.4f m", saved.n,
                     saved.mu_m, saved.sigma_m)

    def _save_state(self) -> None:
        if self.state_store is not None and (self.profile is None or not self.profile.pending):
            n, mu, sigma = self.pipeline.monitor.detector.dbscan.state()
            self.state_store.save(AdaptiveState(n, mu, sigma))

    def _alert(self, verdict: Verdict, active: bool) -> None:
        attack = self.states.event.attack if self.states.event is not None else verdict.attack
        self.publisher.alert(attack, verdict, active)

    def _status(self) -> can.Message:
        state, note = self.states.state, None
        if self.profile is not None:
            state, note = self.profile.shown(state)
        grid = self.quantum.status_note() if self.quantum is not None else None
        if grid is not None:
            note = grid if note is None else f"{note}; {grid}"
        if self.quantum is not None and self.quantum.holding and state is DaemonState.OK:
            state = DaemonState.STARTING
        return self.publisher.status(
            state, note, self.states.event, self._onset_wall_s, self.nmea.stats.bad_sentences,
            self.decoder.bad_total, self.mailbox.dropped + self.inbox.dropped,
            self.states.gps_fix(self.clock.monotonic()), self._alarm_state(), self.recorder.lost,
            self.receiver_noisy)

    def _alarm_state(self) -> AlarmState:
        """The alarm machine's state after the last judged fix (calm before any)."""
        return self.last_verdict.alarm_state if self.last_verdict is not None else AlarmState.CALM
