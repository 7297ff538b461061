"""Fixtures shared by the test modules."""

from __future__ import annotations

import os
import tty
from collections.abc import Iterator

import pytest


@pytest.fixture
def pty_path() -> Iterator[str]:
    """A raw pty for a daemon's GPS port: the path of its slave end (nothing is written)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    yield os.ttyname(slave)
    os.close(master)
    os.close(slave)
