"""The daemon loop's input side without running it: the CAN inbox and what STATUS counts."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from gpsguard.config import load_config
from gpsguard.frames import FrameCodec
from gpsguard.runtime import service
from gpsguard.runtime.assemble import build_daemon
from gpsguard.runtime.clock import SystemClock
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
    daemon.on_message_received(frame)
    assert len(daemon._inbox) == 1 and daemon._queue.empty()
    daemon._want_can = True
    daemon.on_message_received(frame)
    assert len(daemon._inbox) == 2
    assert daemon._queue.get_nowait()[0] == "can_wake"
    daemon._take_can()
    assert not daemon._inbox
    assert daemon.pipeline.speed.newest_s is not None


def test_a_full_inbox_drops_and_counts_frames_and_status_reports_them(
        daemon: service.Daemon, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(service, "QUEUE_LIMIT", 50)
    frame = FrameCodec().speed_frame(36.0)
    for _ in range(60):
        daemon.on_message_received(frame)
    assert len(daemon._inbox) == 50
    assert daemon.counters.can_dropped == 10
    status = FrameCodec().decode(daemon._status())
    assert status["DROPPED"] == 10
