"""Fault log: one safe JSON line per record, rotation, durability, disk full, freeze frames;
the views that read them back are in test_faults_views.py."""

from __future__ import annotations

import calendar
import contextlib
import errno
import json
import logging
import math
import os
import re
import shutil
import stat
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from gpsguard import faultlog
from gpsguard.faultlog import FaultLog, FreezeFrame, new_event_id, read_log

HOSTILE = 'quote " backslash \\ newline \n cr \r nul \x00 esc \x1b[2J del \x7f ls \u2028 ' \
          '} {"kind": "onset", "event_id": "forged"}'
CANDUMP_LINE = re.compile(r"^\(\d+\.\d{6}\) \w+ (?:[0-9A-F]{3}|[0-9A-F]{8})#(?:[0-9A-F]{2})*(?: [RT])?$")


def lines_of(path: Path) -> list[bytes]:
    data = path.read_bytes()
    assert data.endswith(b"\n")
    return data.split(b"\n")[:-1]


def test_hostile_values_stay_one_valid_json_line_each(tmp_path: Path) -> None:
    log = FaultLog(tmp_path, 1_000_000, 2)
    records: list[dict[str, Any]] = [{"kind": "onset", "event_id": "a", "note": HOSTILE, "score": math.nan,
                "nested": {"inf": math.inf, "ninf": -math.inf, "list": [1.5, math.nan, HOSTILE]},
                "np": np.float32(0.5), "count": np.int64(3)},
               {"kind": "clear", "event_id": "a", HOSTILE: "key too"},
               {"kind": "sample", "event_id": "a", "score": 1.25}]
    for record in records:
        log.write(record)
    lines = lines_of(tmp_path / "faults.jsonl")
    assert len(lines) == 3
    assert all(b < 0x80 and b >= 0x20 for line in lines for b in line)  # printable ASCII only
    first = json.loads(lines[0])
    assert first["note"] == HOSTILE and first["score"] is None
    assert first["nested"] == {"inf": None, "ninf": None, "list": [1.5, None, HOSTILE]}
    assert (first["np"], first["count"]) == (0.5, 3)
    assert json.loads(lines[1])[HOSTILE] == "key too"
    assert [json.loads(x)["kind"] for x in lines] == ["onset", "clear", "sample"]
    assert lines[0] == json.dumps(json.loads(lines[0]), sort_keys=True).encode()


def test_values_that_are_not_json_data_are_a_bug_not_a_lost_record(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="not JSON data"):
        FaultLog(tmp_path, 10_000, 1).write({"kind": "onset", "x": object()})


def test_rotation_at_max_bytes_keeps_backups_files(tmp_path: Path) -> None:
    log = FaultLog(tmp_path, max_bytes=1000, backups=3)
    for i in range(100):
        log.write({"kind": "sample", "event_id": "e", "seq": i, "pad": "x" * 60})
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["faults.jsonl", "faults.jsonl.1", "faults.jsonl.2", "faults.jsonl.3"]
    assert all(p.stat().st_size <= 1000 for p in tmp_path.iterdir())
    seqs = [r["seq"] for r in read_log(tmp_path).records]
    assert seqs == list(range(100 - len(seqs), 100))  # oldest first, nothing missing in between
    line_bytes = len(lines_of(tmp_path / "faults.jsonl")[0]) + 1
    for n in (1, 2, 3):  # a file is rotated only when the next record would not fit
        assert (tmp_path / f"faults.jsonl.{n}").stat().st_size > 1000 - line_bytes


def test_a_written_record_is_fsynced_and_survives_reopening(tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[int] = []
    real_fsync = os.fsync

    def spy(fd: int) -> None:
        synced.append(os.fstat(fd).st_size)
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", spy)
    FaultLog(tmp_path, 10_000, 1).write({"kind": "onset", "event_id": "e1"})
    line = (tmp_path / "faults.jsonl").read_bytes()
    assert line.endswith(b"\n") and len(line) in synced  # synced with the whole record in
    reopened = FaultLog(tmp_path, 10_000, 1)
    reopened.write({"kind": "clear", "event_id": "e1"})
    assert [r["kind"] for r in read_log(tmp_path).records] == ["onset", "clear"]


def test_a_torn_last_line_costs_only_itself(tmp_path: Path) -> None:
    (tmp_path / "faults.jsonl").write_bytes(b'{"kind": "onset", "event_id": "e0"}\n{"kind": "sam')
    FaultLog(tmp_path, 10_000, 1).write({"kind": "onset", "event_id": "e1"})
    contents = read_log(tmp_path)
    assert [r["event_id"] for r in contents.records] == ["e0", "e1"]
    assert contents.unreadable == 1


def test_file_mode_is_0640_whatever_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o077)
    try:
        log = FaultLog(tmp_path, 200, 2)
        for i in range(5):
            log.write({"kind": "sample", "seq": i, "pad": "y" * 80})
    finally:
        os.umask(old)
    assert (tmp_path / "faults.jsonl.1").exists()
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in tmp_path.iterdir()}
    assert set(modes.values()) == {0o640}, modes


def test_disk_full_does_not_raise_and_logging_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      caplog: pytest.LogCaptureFixture) -> None:
    now = [0.0]
    log = FaultLog(tmp_path, 100_000, 1, clock=lambda: now[0])
    log.write({"kind": "onset", "event_id": "before"})
    real_write_all = faultlog.files.write_all

    def half_then_full(fd: int, data: bytes) -> None:
        os.write(fd, data[: len(data) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(faultlog.files, "write_all", half_then_full)
    with caplog.at_level(logging.WARNING, logger="gpsguard.faultlog"):
        for i in range(3):
            log.write({"kind": "sample", "event_id": "during", "seq": i})
        assert not log.healthy and log.lost == 3
        monkeypatch.setattr(faultlog.files, "write_all", real_write_all)
        now[0] = faultlog.SETTLE_S
        log.write({"kind": "clear", "event_id": "after"})
    assert log.healthy and log.lost == 3
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and "No space left" in errors[0].getMessage()
    assert any("after 3 lost records" in r.getMessage() for r in caplog.records)
    contents = read_log(tmp_path)
    assert contents.unreadable == 0  # the half-written lines were taken back
    assert [r["event_id"] for r in contents.records] == ["before", "after"]
    assert contents.records[1]["records_lost_before"] == 3


def test_a_disk_hovering_at_full_is_one_outage_said_once(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch,
                                                         caplog: pytest.LogCaptureFixture) -> None:
    now = [0.0]
    log = FaultLog(tmp_path, 100_000, 1, clock=lambda: now[0])
    real_write_all = faultlog.files.write_all
    fits = iter([False, False, True, False, True, True, False, False] + [True] * 30)

    def sometimes_full(fd: int, data: bytes) -> None:
        if not next(fits):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_write_all(fd, data)

    monkeypatch.setattr(faultlog.files, "write_all", sometimes_full)
    with caplog.at_level(logging.WARNING, logger="gpsguard.faultlog"):
        for i in range(38):
            now[0] = i * 1.0  # one record a second
            log.write({"kind": "sample", "event_id": "e", "seq": i})
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 2, messages
    assert "write failed" in messages[0] and "after 5 lost records" in messages[1]
    assert caplog.records[1].created >= caplog.records[0].created
    written = read_log(tmp_path).records
    assert len(written) == 38 - 5 and log.lost == 5
    assert sum(r.get("records_lost_before", 0) for r in written) == 5
    assert [r["seq"] for r in written if "records_lost_before" in r] == [2, 4, 8]


@contextlib.contextmanager
def tiny_filesystem(folder: Path, size: str) -> Iterator[Path]:
    if os.geteuid() != 0 or not shutil.which("mount"):
        pytest.skip("needs root to mount a small tmpfs")
    folder.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                      capture_output=True).returncode:
        pytest.skip("cannot mount tmpfs here")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=True)


def test_really_full_filesystem_then_space_returns(tmp_path: Path) -> None:
    with tiny_filesystem(tmp_path / "small", "64k") as folder:
        log = FaultLog(folder, 1_000_000, 1)
        log.write({"kind": "onset", "event_id": "before"})
        filler = folder / "filler"
        fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
        with contextlib.suppress(OSError):
            while True:
                os.write(fd, b"\0" * 4096)
        os.close(fd)
        big = {"kind": "sample", "event_id": "during", "pad": "z" * 20_000}
        log.write(big)
        assert not log.healthy and log.lost == 1
        filler.unlink()
        log.write({"kind": "clear", "event_id": "after"})
        assert log.healthy
        contents = read_log(folder)
        assert [r["event_id"] for r in contents.records] == ["before", "after"]
        assert contents.unreadable == 0


def test_event_ids_are_utc_sortable_and_distinct_per_epoch() -> None:
    t = calendar.timegm((2026, 12, 13, 22, 15, 3)) + 0.412
    assert new_event_id(t) == "20261213T221503Z-4120"
    later = [new_event_id(t + k * 0.05) for k in range(40)]  # 20 Hz onsets, worst case
    assert len(set(later)) == 40 and sorted(later) == later
    second = calendar.timegm((2026, 12, 13, 22, 15, 3))
    assert new_event_id(second + 0.99995) == "20261213T221503Z-9999"
    assert new_event_id(second + 1.0) == "20261213T221504Z-0000"


# --- freeze frames -------------------------------------------------------------------------

def frame(k: int) -> can.Message:
    return can.Message(arbitration_id=0x5B0, is_extended_id=False, channel="can0",
                       data=k.to_bytes(2, "little") + bytes(6))


def test_freeze_frame_writes_the_window_around_the_onset_as_candump(tmp_path: Path) -> None:
    ff = FreezeFrame(tmp_path, freeze_frame_s=5.0)
    paths: dict[str, str] = {}
    for k in range(401):  # 10 Hz for 40 s
        t = k / 10
        ff.add_can(frame(k), t)
        ff.add_can(can.Message(arbitration_id=0x18FEF1E5, is_extended_id=True, channel="can0",
                               data=b"\x01\x02"), t)
        ff.add_nmea(f"$GPTXT,{k}*00\r\n", t)
        if k == 200:
            paths = ff.trigger("E1", t)
        if k == 249:
            assert ff.poll(t) == []  # the window is still open
        if k == 250:
            assert ff.poll(t) == ["E1"]
    assert paths == {"can": "freeze/E1.log", "nmea": "freeze/E1.nmea"}
    log_path = tmp_path / paths["can"]
    messages = list(can.LogReader(str(log_path)))
    standard = [m for m in messages if not m.is_extended_id]
    assert [int.from_bytes(m.data[:2], "little") for m in standard] == list(range(150, 251))
    assert [m.timestamp for m in standard] == pytest.approx([k / 10 for k in range(150, 251)])
    assert len(messages) == 2 * 101 and all(m.channel == "can0" for m in messages)
    assert all(CANDUMP_LINE.match(line) for line in log_path.read_text().splitlines())
    nmea = (tmp_path / paths["nmea"]).read_bytes().split(b"\r\n")
    assert nmea[-1] == b"" and nmea[0] == b"$GPTXT,150*00" and nmea[-2] == b"$GPTXT,250*00"
    assert len(nmea) - 1 == 101
    assert stat.S_IMODE(log_path.stat().st_mode) == 0o640
    assert not list((tmp_path / "freeze").glob("*.tmp"))


def test_freeze_frame_log_replays_with_can_utils(tmp_path: Path) -> None:
    log2long = shutil.which("log2long")  # same frame parser as canplayer, needs no interface
    if not log2long:
        pytest.skip("can-utils not installed (apt-get install can-utils)")
    ff = FreezeFrame(tmp_path, freeze_frame_s=1.0)
    for k in range(30):
        ff.add_can(frame(k), 100 + k / 10)
        if k == 10:
            ff.add_can(can.Message(arbitration_id=0x18FEF1E5, is_extended_id=True, data=b"\xaa"), 101.0)
            ff.trigger("E2", 101.0)
        ff.poll(100 + k / 10)
    text = (tmp_path / "freeze" / "E2.log").read_text()
    out = subprocess.run([log2long], input=text, capture_output=True, text=True, check=True).stdout
    assert len(out.splitlines()) == len(text.splitlines()) == 22
    assert "18FEF1E5" in out and "5B0" in out


def test_nmea_lines_are_kept_as_received_with_control_characters_escaped(tmp_path: Path) -> None:
    ff = FreezeFrame(tmp_path, freeze_frame_s=1.0)
    ff.add_nmea("$GPRMC,1*00\r\n", 0.5)
    ff.add_nmea("$GPGGA,\x00\x1b[2J\rinjected\n", 1.0)
    ff.add_nmea("$GPGSV,caf\u00e9", 1.5)
    ff.trigger("E3", 1.0)
    ff.poll(2.0)
    assert (tmp_path / "freeze" / "E3.nmea").read_bytes() == (
        b"$GPRMC,1*00\r\n$GPGGA,\\x00\\x1b[2J\\x0dinjected\r\n$GPGSV,caf\\xe9\r\n")


def test_overlapping_onsets_each_get_their_own_window(tmp_path: Path) -> None:
    ff = FreezeFrame(tmp_path, freeze_frame_s=2.0)
    written = []
    for k in range(101):
        t = k / 10
        ff.add_can(frame(k), t)
        if k in (30, 40):
            ff.trigger(f"E{k}", t)
        written += ff.poll(t)
    assert written == ["E30", "E40"]
    for onset in (30, 40):
        ks = [int.from_bytes(m.data[:2], "little")
              for m in can.LogReader(str(tmp_path / "freeze" / f"E{onset}.log"))]
        assert ks == list(range(onset - 20, onset + 21))


def test_memory_is_bounded_by_time_and_by_count() -> None:
    ff = FreezeFrame(Path("/nonexistent"), freeze_frame_s=1.0, max_frames=50, max_lines=5)
    for k in range(1000):
        ff.add_can(frame(k), k / 100)
        ff.add_nmea("$GPTXT", k / 100)
    assert ff.buffered == (50, 5)
    slow = FreezeFrame(Path("/nonexistent"), freeze_frame_s=1.0, lag_s=0.5)
    for k in range(1000):
        slow.add_can(frame(k), k / 10)
    assert slow.buffered[0] == 16  # the last 1 + 0.5 s only, while no onset is pending


def test_an_onset_judged_late_still_gets_its_whole_window(tmp_path: Path) -> None:
    ff = FreezeFrame(tmp_path, freeze_frame_s=2.0, lag_s=2.0)
    for k in range(101):
        ff.add_can(frame(k), k / 10)
    ff.trigger("late", 8.5)  # the verdict about t = 8.5 s arrives at t = 10 s
    for k in range(101, 111):
        ff.add_can(frame(k), k / 10)
        ff.poll(k / 10)
    ks = [int.from_bytes(m.data[:2], "little")
          for m in can.LogReader(str(tmp_path / "freeze" / "late.log"))]
    assert ks == list(range(65, 106))


def test_close_writes_pending_freeze_frames(tmp_path: Path) -> None:
    ff = FreezeFrame(tmp_path, freeze_frame_s=10.0)
    for k in range(20):
        ff.add_can(frame(k), k / 10)
    ff.trigger("E4", 1.0)
    assert ff.close() == ["E4"]
    assert len(list(can.LogReader(str(tmp_path / "freeze" / "E4.log")))) == 20


def test_freeze_frames_off(tmp_path: Path) -> None:
    ff = FreezeFrame(tmp_path, freeze_frame_s=0.0)
    ff.add_can(frame(1), 0.0)
    assert ff.trigger("E5", 0.0) == {}
    assert ff.poll(100.0) == [] and ff.close() == []
    assert not (tmp_path / "freeze").exists()


def test_oldest_freeze_frames_are_pruned_to_the_disk_budget(tmp_path: Path) -> None:
    ff = FreezeFrame(tmp_path, freeze_frame_s=1.0, max_total_bytes=6000)
    for e in range(5):
        for k in range(41):  # ~1.7 kB of candump per event
            ff.add_can(frame(k), e * 10 + k / 20)
            if k == 20:
                ff.trigger(f"E{e}", e * 10 + 1.0)
        ff.poll(e * 10 + 2.0)
    left = sorted(p.name for p in (tmp_path / "freeze").iterdir())
    assert left[-2:] == ["E4.log", "E4.nmea"] and "E0.log" not in left
    assert sum(p.stat().st_size for p in (tmp_path / "freeze").iterdir()) <= 6000


def test_a_failed_freeze_frame_write_is_counted_not_raised(tmp_path: Path) -> None:
    (tmp_path / "freeze").write_text("a file where the folder should be")
    ff = FreezeFrame(tmp_path, freeze_frame_s=1.0)
    ff.add_can(frame(1), 0.0)
    ff.trigger("E6", 0.0)
    assert ff.poll(5.0) == []
    assert not ff.healthy and ff.lost == 1


def test_records_have_the_documented_fields() -> None:
    docs = (Path(__file__).resolve().parent.parent / "docs" / "fault-log.md").read_text()
    for name in ("event_id", "kind", "time_utc", "monotonic_s", "attack_type", "displacement_error_m",
                 "speed_error_mps", "epsilon_m", "score", "thresholds", "gps_fix", "model_identity",
                 "calibration", "can", "freeze_frame", "cleared_because", "duration_s",
                 "max_score", "threshold_m", "records_lost_before", "adaptive_mu_m", "anomalous",
                 "latched", "consistency_score", "consistency_residual_m"):
        assert f"`{name}`" in docs, name
