"""What the daemon tells the outside: ALERT and STATUS on the bus, its state to systemd, and
one log line for each change of either.

A frame that cannot be sent (the bus is down, the queue is full) is counted
(``send_errors``) and said once per outage; STATUS and ALERT go on being sent on their
schedule, so the first one after the bus is back says where things stand.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import can

from gpsguard.core.alarm import AlarmState
from gpsguard.core.detector import AttackType
from gpsguard.core.monitor import Verdict
from gpsguard.frames import DaemonState, FrameCodec
from gpsguard.runtime.events import Event
from gpsguard.runtime.notify import SystemdNotifier, status_text

log = logging.getLogger("gpsguard")

NOISY_NOTE = "receiver noisier than its profile"
"""What ``systemctl status`` adds while STATUS RECEIVER_NOISY is set."""


class Publisher:
    """Builds and sends the daemon's frames; tells systemd what STATUS says."""

    def __init__(self, send_frame: Callable[[can.Message], None], codec: FrameCodec,
                 notifier: SystemdNotifier, count: Callable[[str], None]) -> None:
        self.send_frame = send_frame
        self.codec = codec
        self.notifier = notifier
        self.count = count
        self._reported = DaemonState.STARTING
        self._send_failing = False

    def send(self, msg: can.Message) -> None:
        try:
            self.send_frame(msg)
        except (can.CanError, OSError) as exc:
            self.count("send_errors")
            if not self._send_failing:  # once per outage: STATUS and ALERT keep trying
                log.error("cannot send %s: %s", hex(msg.arbitration_id), exc)
                self._send_failing = True
            return
        if self._send_failing:
            log.warning("CAN send recovered")
            self._send_failing = False

    def alert(self, attack: AttackType, verdict: Verdict, active: bool) -> None:
        """ALERT for the event's ``attack`` with the last verdict's figures."""
        # the frame saturates large values itself; a NaN (no estimate) goes out as 0
        disp, speed, eps, score = (v if math.isfinite(v) else 0.0 for v in (
            verdict.displacement_error_m, verdict.speed_error_mps, verdict.epsilon_m, verdict.score))
        self.send(self.codec.alert(attack, disp, speed, eps, score, active, verdict.alarm_state))

    def status(self, state: DaemonState, note: str | None, event: Event | None,
               onset_wall_s: float | None, bad_nmea: int, bad_can: int, dropped: int,
               gps_fix: bool, alarm_state: AlarmState, log_lost: int,
               receiver_noisy: bool) -> can.Message:
        """The STATUS frame (sent by the caller), after telling systemd the same."""
        if state != self._reported:
            # one line per change of what STATUS says: visible even while the bus is down
            log.info("state %s -> %s", self._reported.label, state.label)
            self._reported = state
        if receiver_noisy:
            note = NOISY_NOTE + ("" if note is None else f"; {note}")
        self.notifier.status(status_text(state, event, onset_wall_s, note))
        return self.codec.status(state, bad_nmea, bad_can, dropped, gps_fix, alarm_state,
                                 log_lost, receiver_noisy)
