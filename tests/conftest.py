"""Fixtures shared by the test modules."""

from __future__ import annotations

import os
import socket
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest


@pytest.fixture
def pty_path() -> Iterator[str]:
    """A raw pty for a daemon's GPS port: the path of its slave end (nothing is written)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    yield os.ttyname(slave)
    os.close(master)
    os.close(slave)


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    """A bound systemd notify socket (as NOTIFY_SOCKET names it) and its path."""
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(60.0)
    yield sock, path
    sock.close()
