"""File primitives of the fault log and the daemon's state: whole writes, 0640/0750 modes
whatever the umask, fsync'd renames."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

FILE_MODE = 0o640
DIR_MODE = 0o750


def write_all(fd: int, data: bytes) -> None:
    """``os.write`` until all of ``data`` is written (a write may be short)."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def make_dir(directory: Path) -> None:
    """Create ``directory`` and any missing parents with mode 0750, whatever the umask.

    A folder that already exists is left as it is: its owner (systemd's ``LogsDirectory=``,
    an administrator) chose its mode.
    """
    missing = []
    folder = Path(directory)
    while not folder.exists():
        missing.append(folder)
        folder = folder.parent
    for folder in reversed(missing):
        try:
            folder.mkdir(mode=DIR_MODE)
        except FileExistsError:
            continue
        os.chmod(folder, DIR_MODE)


def fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path, fill: Any) -> None:
    """Write via ``<path>.tmp`` + fsync + rename, mode 0640: a reader never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, FILE_MODE)
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, "w", encoding="ascii", newline="") as fh:
            fill(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)
