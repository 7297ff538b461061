"""systemd's notify protocol (READY=1, STATUS=, WATCHDOG=1, STOPPING=1) without extra packages."""

from __future__ import annotations

import contextlib
import socket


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
