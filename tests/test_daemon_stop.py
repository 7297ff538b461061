"""The daemon stops when asked, whatever its receive thread is doing: here, handing over CAN
frames faster than the loop can take them (a starved gateway, a flooded bus)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from gpsguard.config import load_config
from gpsguard.frames import FrameCodec
from gpsguard.runtime.assemble import build_daemon
from gpsguard.runtime.clock import SystemClock
from gpsguard.runtime.messages import QUEUE_LIMIT
from gpsguard.runtime.service import Daemon
from gpsguard_tools.demo import demo_config_text

STOP_WITHIN_S = 2.0
WAIT_S = 30.0
STATUS_FRAMES = 3
"""STATUS frames the loop must send during the flood: it keeps its deadlines."""


class FloodingBus(can.BusABC):
    """Every receive returns a speed frame at once; sends are kept."""

    def __init__(self) -> None:
        super().__init__(channel="flood")
        self.codec = FrameCodec()
        self.frame = self.codec.speed_frame(36.0)
        self.received = 0
        self.status: list[can.Message] = []
        self.flooded = threading.Event()
        """Set once the receive thread has handed over more frames than the inbox holds."""
        self.statuses = threading.Event()
        """Set once ``STATUS_FRAMES`` STATUS frames were sent after the flood began."""

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self.received += 1
        if self.received > 2 * QUEUE_LIMIT:
            self.flooded.set()
        return can.Message(arbitration_id=self.frame.arbitration_id, data=self.frame.data,
                           is_extended_id=False, timestamp=time.time()), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self.codec.status_id and self.flooded.is_set():
            self.status.append(msg)
            if len(self.status) >= STATUS_FRAMES:
                self.statuses.set()


@pytest.fixture
def flooded(tmp_path: Path) -> Iterator[tuple[Daemon, FloodingBus, threading.Thread]]:
    (tmp_path / "gpsguard.toml").write_text(demo_config_text(tmp_path, "flood", "/dev/null"))
    bus = FloodingBus()
    daemon = build_daemon(load_config(tmp_path / "gpsguard.toml"), bus, SystemClock())
    loop = threading.Thread(target=daemon.run, name="gpsguard-daemon", daemon=True)
    loop.start()
    yield daemon, bus, loop
    daemon.stop()
    loop.join(timeout=WAIT_S)
    bus.shutdown()


def test_a_receive_thread_faster_than_the_loop_neither_holds_up_status_nor_the_stop(
        flooded: tuple[Daemon, FloodingBus, threading.Thread]) -> None:
    daemon, bus, loop = flooded
    assert bus.flooded.wait(WAIT_S)
    assert bus.statuses.wait(WAIT_S), f"{len(bus.status)} STATUS frames during the flood"
    asked_s = time.monotonic()
    daemon.stop()
    loop.join(timeout=WAIT_S)
    assert not loop.is_alive()
    assert time.monotonic() - asked_s < STOP_WITHIN_S
    # what did not fit was counted, and STATUS says so
    assert daemon.inbox.dropped > 0
    assert bus.codec.decode(bus.status[-1])["DROPPED"] > 0
