"""The log folder fills up mid-attack: detection and alerts go on, it is said once, counted
in STATUS, and logging resumes — with the gap recorded — when space returns.

The log folder is a real 1 MiB tmpfs (root; CI runs as root), room for the log and a freeze
frame once the filler is gone. Where mounting is not permitted the same scenario runs with
ENOSPC injected at the file-write boundary instead
(``faultlog.files.write_all`` and the freeze frames' atomic write), and says so.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from gpsguard import faultlog
from gpsguard.faultlog import FaultLog, read_log
from gpsguard.frames import FrameCodec
from gpsguard.runtime.can_gate import CAN_BEHIND_MAX_S, CAN_WAIT_S
from gpsguard_tools.attacks import AttackSpec
from gpsguard_tools.demo import demo_config_text, run_events
from gpsguard_tools.replay import drive_events
from gpsguard_tools.replay_cli import attacked_track
from gpsguard_tools.synth import synthesize_drive

SPEED = 5.0
FULL_FROM_S, FULL_UNTIL_S = 10.0, 40.0
"""Drive seconds from the start: the attack begins at 20 s, inside the full period."""


@contextlib.contextmanager
def log_folder(folder: Path) -> Iterator[bool]:
    """A 1 MiB tmpfs at ``folder`` (yields True), or a plain folder (yields False)."""
    folder.mkdir()
    mounted = os.geteuid() == 0 and shutil.which("mount") is not None and subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1m,mode=0750", "tmpfs", str(folder)],
        capture_output=True).returncode == 0
    try:
        yield mounted
    finally:
        if mounted:
            subprocess.run(["umount", str(folder)], check=True)


class Disk:
    """Fills the folder at ``FULL_FROM_S`` and frees it at ``FULL_UNTIL_S`` (drive time)."""

    def __init__(self, folder: Path, real: bool, monkeypatch: pytest.MonkeyPatch) -> None:
        self.folder = folder
        self.real = real
        self.full = False
        self.filled_bytes = 0
        if not real:  # injected: every write of the log fails while "full"
            write_all, write_atomic = faultlog.files.write_all, faultlog.files.write_atomic

            def refusing_write_all(fd: int, data: bytes) -> None:
                if self.full:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                write_all(fd, data)

            def refusing_write_atomic(path: Path, fill: Any) -> None:
                if self.full:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                write_atomic(path, fill)

            monkeypatch.setattr(faultlog.files, "write_all", refusing_write_all)
            monkeypatch.setattr(faultlog.files, "write_atomic", refusing_write_atomic)

    def at(self, t_rel_s: float, data: bytes) -> bytes:
        if not self.full and FULL_FROM_S <= t_rel_s < FULL_UNTIL_S:
            self.full = True
            if self.real:
                fd = os.open(self.folder / "filler", os.O_WRONLY | os.O_CREAT, 0o600)
                with contextlib.suppress(OSError):
                    while True:
                        self.filled_bytes += os.write(fd, b"\0" * 4096)
                os.close(fd)
        elif self.full and t_rel_s >= FULL_UNTIL_S:
            self.full = False
            if self.real:
                (self.folder / "filler").unlink()
        return data


def earlier_records(folder: Path) -> list[dict[str, Any]]:
    """What an earlier run left: 64.5 kB, so the log rotates while the disk is full."""
    log = FaultLog(folder, 65_536, 5)
    i = 0
    while log.path.stat().st_size < 64_500 if log.path.exists() else True:
        log.write({"kind": "sample", "event_id": "earlier", "seq": i, "pad": "p" * 200})
        i += 1
    return read_log(folder).records


def config_text(channel: str, port: str, folder: Path) -> str:
    return demo_config_text(folder, channel, port).replace("[state]", "max_bytes = 65536\n\n[state]")


@pytest.mark.slow
def test_a_full_log_disk_costs_records_but_never_an_alert(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch,
                                                          caplog: pytest.LogCaptureFixture) -> None:
    drive = synthesize_drive(77, 1.5)
    start = float(drive.speed_t_s[0])
    # ends at 51 s, after the disk came back (40 s): its clear must be logged
    spec = AttackSpec("turn-by-turn", start + 20.0, ramp_s=1.0, hold_s=30.0, magnitude=25.0)
    events = list(drive_events(drive, attacked_track(drive, [spec], 10.0), FrameCodec()))
    with log_folder(tmp_path / "faults") as real:
        before = earlier_records(tmp_path / "faults")
        disk = Disk(tmp_path / "faults", real, monkeypatch)
        with caplog.at_level(logging.INFO):
            result = run_events(tmp_path, SPEED, config_text, events, [spec], disk.at,
                                announce=False)
        contents = read_log(tmp_path / "faults")
        folder_files = sorted(p.name for p in (tmp_path / "faults").iterdir())
    print(f"disk full by {'a real 1 MiB tmpfs' if real else 'injected ENOSPC'}"
          f" (filler {disk.filled_bytes} bytes)")
    # detection went on: the attack that began while the disk was full was alerted
    onsets = [t - result.start_s for t, _ in result.capture.onsets()]
    assert onsets and FULL_FROM_S < onsets[0] < FULL_UNTIL_S, onsets
    assert result.outcomes[0].detected_s is not None
    active = [t - result.start_s for t, s in result.capture.alerts if s["ACTIVE"]]
    assert sum(FULL_FROM_S < t < FULL_UNTIL_S for t in active) > 50  # 10 Hz while full
    # said once, and once more when it came back, with the count
    failed = [r for r in caplog.records if r.name.startswith("gpsguard.faultlog") and "write failed" in
              r.getMessage() and "fault log" in r.getMessage()]
    assert len(failed) == 1, [r.getMessage() for r in failed]
    back = [r.getMessage() for r in caplog.records if "writing again after" in r.getMessage()]
    assert len(back) == 1
    lost = int(back[0].split("after ")[1].split()[0])
    print(f"{lost} fault records lost while full")
    assert lost > 50
    # nothing written before was lost or damaged; the first record after says what is missing
    assert contents.unreadable == 0
    assert contents.records[:len(before)] == before
    after = contents.records[len(before):]
    # (a few records may still fit in the slack of the file's last page after the filler:
    # each record written after lost ones says how many, and they add up)
    gaps = [r for r in after if "records_lost_before" in r]
    assert sum(r["records_lost_before"] for r in gaps) == lost
    # the disk is freed on the replayer's clock, and a record is stamped with its epoch's time,
    # which the daemon judges up to its CAN wait later: the last gap's record is the first
    # written after the disk came back, so its epoch is at most that wait before it
    latest_wait_s = CAN_WAIT_S + CAN_BEHIND_MAX_S
    assert gaps[-1]["monotonic_s"] - result.start_s >= FULL_UNTIL_S - latest_wait_s
    assert [r["kind"] for r in after].count("clear") == 1  # the event's end was logged
    assert "faults.jsonl.1" in folder_files  # rotated while full, nothing deleted
    # STATUS counts them: LOG_LOST rises while full, and ends at the records plus the
    # freeze frame (due 10 s after the onset, still inside the full period)
    log_lost = [(t - result.start_s, int(s["LOG_LOST"])) for t, s in result.capture.status]
    assert all(n == 0 for t, n in log_lost if t < onsets[0])
    assert log_lost[-1][1] == min(255, lost + 1)
    assert [n for _, n in log_lost] == sorted(n for _, n in log_lost)
    assert result.false_alarms == 0
