"""systemd's notify protocol (READY=1, STATUS=, WATCHDOG=1, STOPPING=1) without extra packages,
and the ``STATUS=`` text."""

from __future__ import annotations

import contextlib
import socket

from gpsguard.faultlog import utc_iso
from gpsguard.frames import DaemonState
from gpsguard.runtime.events import Event


class SystemdNotifier:
    """Sends datagrams to the socket systemd named in NOTIFY_SOCKET; silent without one."""

    def __init__(self, socket_path: str | None) -> None:
        self._address: str | None = None
        if socket_path:
            # an abstract socket is written with a leading '@'
            self._address = "\0" + socket_path[1:] if socket_path.startswith("@") else socket_path
        self.status_text: str | None = None
        """The last ``STATUS=`` sent (what ``systemctl status`` shows)."""

    def status(self, text: str, ready: bool = False) -> None:
        """``STATUS=text`` when it differs from the last one sent; ``ready`` sends READY=1 with it
        (and always)."""
        if ready:
            self.status_text = text
            self.notify(f"READY=1\nSTATUS={text}")
        elif text != self.status_text:
            self.status_text = text
            self.notify(f"STATUS={text}")

    def notify(self, state: str) -> None:
        if self._address is None:
            return
        # systemd gone: nothing to tell
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock, \
                contextlib.suppress(OSError):
            sock.sendto(state.encode(), self._address)


def status_text(state: DaemonState, event: Event | None, onset_wall_s: float | None,
                note: str | None = None) -> str:
    """The state for ``systemctl status``: STATUS's state name, and while spoofing its type and
    since when (UTC, from the wall clock at the onset); then ``note`` (auto's profile)."""
    if state is not DaemonState.SPOOFING or event is None:
        return state.label if note is None else f"{state.label}: {note}"
    since = f" since {utc_iso(onset_wall_s)}" if onset_wall_s is not None else ""
    return f"{state.label}: {event.attack.label}{since}" + ("" if note is None else f"; {note}")
