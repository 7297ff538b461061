"""The daemon's CAN bus: one receive thread that reopens the bus when it fails.

python-can's socketcan bus raises ``CanOperationError`` from ``recv`` when the link goes
down (ENETDOWN) or the interface goes away (ENODEV: a USB adapter unplugged, the interface
deleted). The two need different handling:

- ENETDOWN: the socket stays bound and receives again once the link is up. Reopening would
  not help — a socket bound to a down interface reports ENETDOWN at once — so the thread
  keeps the socket and waits for frames.
- anything else (ENODEV, a closed or broken socket): a socket whose interface was
  unregistered never receives again, even once an interface of the same name is back. The
  thread closes the bus and opens a fresh one from the factory, retrying with capped
  exponential backoff while that fails (the interface is missing).

An outage lasts from the first error to the first frame received after it that is not
left over from before it. The daemon hears of it through ``on_event``: ``("can_error",
exc)`` once, at its first error, ``("can_reopen_failed", exc)`` once, at its first failed
reopen, ``("can_reopened", (attempts, seconds))`` each time a fresh bus could be opened,
``("can_recovered", seconds)`` at its end. python-can's socketcan bus logs every failed
open at ERROR ("Could not access SocketCAN device"): with an adapter unplugged that was a
line every 2 s in the journal. The link's own reopen attempts are kept out of that log
(``_QuietOpen``); the daemon reports the outage once, the first failed reopen once, and
the recovery.

Error frames (bus-off, error-passive) are not receive errors: the controller reports them
as frames and they reach the daemon like any other (``controller_errors`` reads them).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import can

from gpsguard.errors import UnavailableError
from gpsguard.runtime.backoff import Backoff

BACKOFF_FIRST_S = 0.1
BACKOFF_MAX_S = 2.0
RECV_TIMEOUT_S = 0.1
BACKLOG_S = 1.0
"""Longer than a socket's receive queue takes to drain after its link went down, on a
machine that keeps up; used where the frames' stamps say nothing (not the wall clock)."""
WALL_STAMPS_S = 60.0
"""Frames stamped within this of the wall clock are SocketCAN's (the kernel stamps each on
arrival with the wall clock): one stamped after an outage began is new, however long a
starved process took to drain the backlog (in the bench VM under load, over 1 s)."""
BACKLOG_WALL_S = 10.0
"""With wall-clock stamps, frames are new after this long anyway (the wall clock may have
been set back meanwhile, and a busy bus never goes quiet)."""

# linux/can/error.h: the class bits of an error frame's id and the controller status byte
CAN_ERR_CRTL = 0x004
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40


SOCKETCAN_LOGGER = "can.interfaces.socketcan.socketcan"
"""python-can's socketcan bus logs failed opens here (``logging.getLogger(__name__)``)."""


CAN_BACKOFF = Backoff(first_s=BACKOFF_FIRST_S, max_s=BACKOFF_MAX_S)
"""Reopening the CAN bus, in real seconds: 0.1 s doubling to 2 s."""


VCAN_HINT = ("for a virtual bus: modprobe vcan && ip link add dev vcan0 type vcan && "
             "ip link set up vcan0; or set another CAN interface")


OPEN_ERRORS = (can.CanError, OSError, ValueError, ImportError)
"""What ``can.Bus(...)`` raises when it cannot open (python-can's socketcan: a bare OSError)."""


def open_error(exc: Exception, interface: str, channel: str) -> UnavailableError:
    """One line for a bus that could not be opened: why, and what to do about it."""
    return UnavailableError(f"cannot open CAN {interface}/{channel}: {exc} "
                            f"({_open_hint(exc, interface)})")


def _open_hint(exc: Exception, interface: str) -> str:
    if "msgpack" in str(exc):
        return f"python-can's {interface} interface needs msgpack: pip install msgpack"
    if isinstance(exc, can.CanInterfaceNotImplementedError | ImportError):
        return (f"python-can cannot use the {interface} interface here; install what it needs "
                "or set another CAN interface")
    code = _errno(exc)
    if code == errno.EAFNOSUPPORT:
        return f"this kernel has no SocketCAN: modprobe can; {VCAN_HINT}"
    if code == errno.ENODEV:
        return f"no such interface: check ip link; {VCAN_HINT}"
    if code in (errno.EPERM, errno.EACCES):
        return "permission denied: run as a user allowed to open it"
    return "check the interface, the channel and that the device is connected"


class CanLink:
    """Owns the bus the daemon receives on and sends through; reopens it after errors."""

    def __init__(self, bus: can.BusABC, open_bus: Callable[[], can.BusABC] | None,
                 on_frame: Callable[[can.Message], None],
                 on_event: Callable[[str, Any], None], backoff: Backoff = CAN_BACKOFF,
                 now: Callable[[], float] = time.monotonic) -> None:
        self.bus = bus
        self.open_bus = open_bus
        self.on_frame = on_frame
        self.on_event = on_event
        self.backoff = backoff
        self.reopens = 0
        self.reopen_failures = 0
        """Fresh buses that could not be opened, over all outages."""
        self.now = now
        self.polled_s = -math.inf
        """When (on ``now``) a receive last returned, with a frame or after its timeout: the
        last time this thread looked at the bus. Far behind ``now``, the thread has not run.
        Set only once that receive's frame is handed to ``on_frame``: whoever reads it, then
        takes what ``on_frame`` was given, has every frame received by then."""
        self._outage_s: float | None = None
        """When the current outage began (monotonic s); None while frames flow."""
        self._attempt = 0
        self._quiet = False
        self._last_stamp_s = 0.0
        self._outage_wall_s = math.inf
        self._wall_stamps = False
        self._original = bus
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._receive, name="can-receive", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        """Stop receiving; a bus this link opened itself is shut down (the first is the caller's)."""
        self._stop.set()
        if self.thread.ident is not None:
            self.thread.join(timeout=2.0)
        with self._lock:
            if self.bus is not self._original:
                self.bus.shutdown()

    def send(self, msg: can.Message) -> None:
        """Send on the current bus; raises ``can.CanError`` as ``BusABC.send`` does."""
        with self._lock:
            self.bus.send(msg)

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(RECV_TIMEOUT_S)
            except (can.CanError, OSError) as exc:
                self.polled_s = self.now()  # looked, and the bus is not there
                self._on_failure(exc)
                continue
            looked_s = self.now()
            if msg is None:
                self.polled_s = looked_s
                self._quiet = True
                continue
            if self._outage_s is not None and self._is_new(msg):
                self.on_event("can_recovered", time.monotonic() - self._outage_s)
                self._outage_s = None
                self._attempt = 0
            self._last_stamp_s = msg.timestamp
            self.on_frame(msg)
            self.polled_s = looked_s

    def _is_new(self, msg: can.Message) -> bool:
        """Frames after an error may be ones queued before it (a link that went down still
        hands out its backlog): new ones come after a quiet receive, a fresh bus, stamped
        after the outage began (SocketCAN's wall-clock stamps), or a while."""
        assert self._outage_s is not None
        if self._quiet or (self._wall_stamps and msg.timestamp > self._outage_wall_s):
            return True
        return time.monotonic() - self._outage_s > (BACKLOG_WALL_S if self._wall_stamps
                                                     else BACKLOG_S)

    def _on_failure(self, exc: Exception) -> None:
        self._quiet = False
        if self._outage_s is None:
            self._outage_s = time.monotonic()
            self._outage_wall_s = time.time()
            self._wall_stamps = abs(self._last_stamp_s - self._outage_wall_s) < WALL_STAMPS_S
            self.on_event("can_error", exc)
        if _errno(exc) == errno.ENETDOWN or self.open_bus is None:
            # the link is down (or there is nothing to reopen with): same socket, after a pause
            self._stop.wait(self.backoff.first_s)
            return
        self._reopen()

    def _reopen(self) -> None:
        """Close the bus, open a fresh one, backing off while that fails."""
        assert self.open_bus is not None and self._outage_s is not None
        while not self._stop.is_set():
            self._attempt += 1
            if self._stop.wait(self.backoff.delay_s(self._attempt - 1)):
                return
            try:
                with _QuietOpen():
                    fresh = self.open_bus()
            except (can.CanError, OSError, ValueError) as exc:
                self.reopen_failures += 1
                if self._attempt == 1:
                    self.on_event("can_reopen_failed", exc)
                continue
            with self._lock:
                old, self.bus = self.bus, fresh
            _shutdown_quietly(old)
            self._quiet = True  # nothing on a fresh socket predates it
            self.reopens += 1
            self.on_event("can_reopened", (self._attempt, time.monotonic() - self._outage_s))
            return


class _QuietOpen(logging.Filter):
    """While the link opens a fresh bus: python-can's socketcan records from this thread are
    dropped (the link reports the failure itself, once per outage); other threads' pass."""

    def __init__(self) -> None:
        super().__init__()
        self._thread = threading.get_ident()

    def filter(self, record: logging.LogRecord) -> bool:
        return record.thread != self._thread

    def __enter__(self) -> None:
        logging.getLogger(SOCKETCAN_LOGGER).addFilter(self)

    def __exit__(self, *exc: object) -> None:
        logging.getLogger(SOCKETCAN_LOGGER).removeFilter(self)


def _errno(exc: Exception) -> int | None:
    code = getattr(exc, "error_code", None) if isinstance(exc, can.CanError) else None
    return code if isinstance(code, int) else getattr(exc, "errno", None)


def _shutdown_quietly(bus: can.BusABC) -> None:
    # a bus that failed may fail to close as well; it is dropped either way
    with contextlib.suppress(can.CanError, OSError):
        bus.shutdown()


def controller_errors(msg: can.Message) -> list[str]:
    """What an error frame says about the controller: "bus-off", "error-passive",
    "error-active" (back from passive), "restarted"; [] for other error classes."""
    out = []
    if msg.arbitration_id & CAN_ERR_BUSOFF:
        out.append("bus-off")
    if msg.arbitration_id & CAN_ERR_CRTL and len(msg.data) > 1:
        status = msg.data[1]
        if status & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            out.append("error-passive")
        if status & CAN_ERR_CRTL_ACTIVE:
            out.append("error-active")
    if msg.arbitration_id & CAN_ERR_RESTARTED:
        out.append("restarted")
    return out
