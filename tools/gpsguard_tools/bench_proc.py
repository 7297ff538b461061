"""A process's CPU time and memory, read from /proc (Linux).

Peak memory is the kernel's per-address-space high-water mark (``VmHWM``), read from the
process itself. ``getrusage``'s ``ru_maxrss`` is not used for children: on Linux it carries
over the high-water mark of the parent image a child was forked from, so a child of a
process that loaded torch would report torch's memory as its own.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def memory_mb(pid: int | str = "self") -> dict[str, float]:
    """``VmRSS`` and ``VmHWM`` of a process, in MiB (empty if it has gone)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return {}
    values = {}
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            values[key] = int(rest.split()[0]) / 1024.0
    return values


def pss_mb(pid: int) -> float:
    """Proportional set size (shared pages split between their users), MiB; 0 if gone."""
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def descendants(pid: int) -> list[int]:
    """``pid`` and every live process below it."""
    parents: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        parents.setdefault(ppid, []).append(int(stat.parent.name))
    tree, todo = [], [pid]
    while todo:
        p = todo.pop()
        tree.append(p)
        todo += parents.get(p, [])
    return tree


class TreeMemory:
    """Samples a process tree's memory until ``stop``: the largest process, and the total.

    The largest process is exact (each process's own high-water mark, read while it lives);
    the total is the largest sum of PSS seen at one sampling instant.
    """

    def __init__(self, pid: int, period_s: float = 0.5) -> None:
        self.pid = pid
        self.period_s = period_s
        self.peak_process_mb = 0.0
        self.peak_total_pss_mb = 0.0
        self.processes_seen: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-memory", daemon=True)

    def start(self) -> TreeMemory:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while True:
            tree = descendants(self.pid)
            self.processes_seen.update(tree)
            for p in tree:
                self.peak_process_mb = max(self.peak_process_mb, memory_mb(p).get("VmHWM", 0.0))
            self.peak_total_pss_mb = max(self.peak_total_pss_mb, sum(pss_mb(p) for p in tree))
            if self._stop.wait(self.period_s):
                return


@contextmanager
def patched(cls: type, methods: dict[str, Callable[..., Any]]) -> Iterator[None]:
    """``cls``'s methods named in ``methods`` replaced by them, in this process only (a
    bench's instrumented child); the originals are put back on exit."""
    original = {name: getattr(cls, name) for name in methods}
    for name, method in methods.items():
        setattr(cls, name, method)
    try:
        yield
    finally:
        for name, method in original.items():
            setattr(cls, name, method)
