"""The daemon loop's input side without running it: the CAN inbox and what STATUS counts, and
what systemd is told (``STATUS=``)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from gpsguard.config import load_config
from gpsguard.core.detector import AttackType
from gpsguard.frames import DaemonState, FrameCodec
from gpsguard.runtime import service
from gpsguard.runtime.assemble import build_daemon
from gpsguard.runtime.clock import SystemClock
from gpsguard.runtime.events import Event
from gpsguard.runtime.messages import (
    CanFailed,
    CanRecovered,
    CanReopened,
    CanReopenFailed,
    CanWake,
    Mailbox,
    NmeaRead,
    can_link_message,
)
from gpsguard.runtime.notify import SystemdNotifier
from gpsguard_tools.demo import demo_config_text


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[service.Daemon]:
    (tmp_path / "gpsguard.toml").write_text(demo_config_text(tmp_path, "test-service", "/dev/null"))
    bus = can.Bus(interface="virtual", channel="test-service", receive_own_messages=False)
    yield build_daemon(load_config(tmp_path / "gpsguard.toml"), bus, SystemClock())
    bus.shutdown()


def test_frames_wait_in_the_inbox_without_waking_the_loop_unless_an_epoch_waits(
        daemon: service.Daemon) -> None:
    frame = FrameCodec().speed_frame(36.0)
    daemon.inbox.on_message_received(frame)
    assert len(daemon.inbox) == 1 and len(daemon.mailbox) == 0
    daemon.inbox.wake_on_frame = True
    daemon.inbox.on_message_received(frame)
    assert len(daemon.inbox) == 2
    woken = daemon.mailbox.get(0.0)
    assert woken is not None and woken[0] == CanWake()
    daemon._take_can()
    assert not daemon.inbox
    assert daemon.pipeline.speed.newest_s is not None


def test_a_full_inbox_drops_and_counts_frames_and_status_reports_them(
        daemon: service.Daemon) -> None:
    daemon.inbox.limit = 50
    frame = FrameCodec().speed_frame(36.0)
    for _ in range(60):
        daemon.inbox.on_message_received(frame)
    assert len(daemon.inbox) == 50
    assert daemon.inbox.dropped == 10
    status = FrameCodec().decode(daemon._status())
    assert status["DROPPED"] == 10


def test_a_full_mailbox_drops_and_counts_messages() -> None:
    mailbox = Mailbox(lambda: 7.0, limit=2)
    for k in range(3):
        mailbox.put(NmeaRead(bytes([k])))
    assert mailbox.dropped == 1
    assert mailbox.get(0.0) == (NmeaRead(b"\x00"), 7.0)
    assert mailbox.get(0.0) == (NmeaRead(b"\x01"), 7.0)
    assert mailbox.get(0.0) is None


def test_can_link_events_become_typed_messages() -> None:
    error = OSError(100, "Network is down")
    assert can_link_message("can_error", error) == CanFailed(error)
    assert can_link_message("can_recovered", 1.5) == CanRecovered(1.5)
    assert can_link_message("can_reopen_failed", error) == CanReopenFailed(error)
    assert can_link_message("can_reopened", (3, 0.7)) == CanReopened(3, 0.7)
    with pytest.raises(ValueError, match="can_typo"):
        can_link_message("can_typo", None)


ONSET_WALL_S = 1_800_000_000.25
"""2027-01-15T08:00:00.250Z"""


@pytest.mark.parametrize(("state", "event", "text"), [
    (DaemonState.STARTING, None, "starting"),
    (DaemonState.OK, None, "ok"),
    (DaemonState.GPS_UNAVAILABLE, None, "gps_unavailable"),
    (DaemonState.CAN_STALE, None, "can_stale"),
    (DaemonState.SPOOFING, Event("e", AttackType.SMALL_BIAS, 12.0, 3.0),
     "spoofing: small_bias since 2027-01-15T08:00:00.250Z"),
])
def test_the_systemd_status_names_the_state_as_the_can_status_frame_does(
        state: DaemonState, event: Event | None, text: str) -> None:
    assert service.status_text(state, event, ONSET_WALL_S) == text
    assert text.split(":")[0] == DaemonState(state).label


class Datagrams(SystemdNotifier):
    def __init__(self) -> None:
        super().__init__("/run/notify-test")
        self.sent: list[str] = []

    def notify(self, state: str) -> None:
        self.sent.append(state)


def test_status_is_sent_at_ready_and_again_only_when_its_text_changes() -> None:
    notifier = Datagrams()
    notifier.status("starting", ready=True)
    for text in ("starting", "ok", "ok", "spoofing: stop since 2027-01-15T08:00:00.250Z",
                 "spoofing: overshoot since 2027-01-15T08:00:00.250Z", "ok", "ok"):
        notifier.status(text)
    assert notifier.sent == ["READY=1\nSTATUS=starting", "STATUS=ok",
                             "STATUS=spoofing: stop since 2027-01-15T08:00:00.250Z",
                             "STATUS=spoofing: overshoot since 2027-01-15T08:00:00.250Z",
                             "STATUS=ok"]
