"""systemd's notify protocol (READY=1, STATUS=, WATCHDOG=1, STOPPING=1) without extra packages,
and the ``STATUS=`` text.

A datagram is sent without waiting: a sender to a unix datagram socket whose queue is full
(``net.unix.max_dgram_qlen``, 10 where systemd has not raised it) otherwise blocks until
someone reads it, and a service manager that stalls, or a socket nobody reads, would then
stop the daemon's loop, and its shutdown. A datagram that finds the queue full is dropped
and counted; a dropped ``STATUS=`` (or ``READY=1``) is sent again with the next status.
"""

from __future__ import annotations

import logging
import socket

from gpsguard.faultlog import utc_iso
from gpsguard.frames import DaemonState
from gpsguard.runtime.events import Event

log = logging.getLogger("gpsguard")


class SystemdNotifier:
    """Sends datagrams to the socket systemd named in NOTIFY_SOCKET; silent without one."""

    def __init__(self, socket_path: str | None) -> None:
        self._address: str | None = None
        if socket_path:
            # an abstract socket is written with a leading '@'
            self._address = "\0" + socket_path[1:] if socket_path.startswith("@") else socket_path
        self.status_text: str | None = None
        """The last ``STATUS=`` sent (what ``systemctl status`` shows)."""
        self.dropped = 0
        """Datagrams dropped because the socket's queue was full (nobody reading it)."""
        self._ready_unsent = False
        self._full = False

    def status(self, text: str, ready: bool = False) -> None:
        """``STATUS=text`` when it differs from the last one sent; ``ready`` sends READY=1 with it
        (and always). One dropped on a full queue is sent again at the next call."""
        dropped = self.dropped
        if ready or self._ready_unsent:
            self.status_text = text
            self.notify(f"READY=1\nSTATUS={text}")
            self._ready_unsent = self.dropped != dropped
        elif text != self.status_text:
            self.status_text = text
            self.notify(f"STATUS={text}")
            if self.dropped != dropped:
                self.status_text = None

    def notify(self, state: str) -> None:
        """Send one datagram now, or drop it (counted in ``dropped``) if the queue is full."""
        if self._address is None:
            return
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            try:
                sock.sendto(state.encode(), socket.MSG_DONTWAIT, self._address)
            except BlockingIOError:
                self.dropped += 1
                if not self._full:  # once per stall: the next datagram that goes says it is over
                    log.warning("systemd notify socket %s is not read: its messages are dropped "
                                "until it is", self._address.lstrip("\0"))
                    self._full = True
                return
            except OSError:
                return  # systemd gone: nothing to tell
        if self._full:
            log.info("systemd notify socket read again (%d messages dropped so far)", self.dropped)
            self._full = False


def status_text(state: DaemonState, event: Event | None, onset_wall_s: float | None,
                note: str | None = None) -> str:
    """The state for ``systemctl status``: STATUS's state name, and while spoofing its type and
    since when (UTC, from the wall clock at the onset); then ``note`` (auto's profile)."""
    if state is not DaemonState.SPOOFING or event is None:
        return state.label if note is None else f"{state.label}: {note}"
    since = f" since {utc_iso(onset_wall_s)}" if onset_wall_s is not None else ""
    return f"{state.label}: {event.attack.label}{since}" + ("" if note is None else f"; {note}")
