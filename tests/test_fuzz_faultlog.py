"""Fault-log safety, generated: text with quotes, newlines, control characters, lone surrogates or
forged JSON never breaks a record's line or adds a record or a key. Through ``FaultLog.write`` and
through the daemon's recorder (NMEA lines of an onset's epoch into the freeze frame), read back with
``read_log``. See docs/reliability.md, "Bad input".
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gpsguard.config import Config, load_config
from gpsguard.core.detector import AttackType
from gpsguard.core.monitor import Monitor, Verdict
from gpsguard.core.predictor import MlpPredictor
from gpsguard.faultlog import FaultLog, read_log
from gpsguard.nmea import GpsEpoch
from gpsguard.runtime.assemble import detector_parts
from gpsguard.runtime.events import Event
from gpsguard.runtime.recorder import FaultRecorder

FUZZ = settings(max_examples=500, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])
FORGERIES = ['"}\n{"kind": "onset", "event_id": "forged"}\n', '\r\n{"injected": 1}', "\\u0022",
             '", "injected": "', "\u2028\u2029\x85", "\x00\x1b[2J\x7f", "\ud800", "}]}\n\n"]
hostile = (st.text(st.characters(codec=None, exclude_categories=()), max_size=80)
           | st.sampled_from(FORGERIES) | st.lists(st.sampled_from(FORGERIES), max_size=4).map("".join))
"""Any text, lone surrogates included (``exclude_categories=()`` lets category Cs in)."""


def lines_of(directory: Path) -> list[bytes]:
    data = (directory / "faults.jsonl").read_bytes()
    assert data.endswith(b"\n")
    return data[:-1].split(b"\n")


@FUZZ
@given(st.lists(hostile, min_size=1, max_size=4), hostile)
def test_any_text_in_values_and_keys_stays_one_record_per_line_with_only_its_keys(
        values: list[str], key: str) -> None:
    records: list[dict[str, Any]] = [
        {"kind": "onset", "event_id": values[0], "note": values[-1], "nested": {"lines": values}},
        {"kind": "sample", "event_id": "e", key: values[0]},
    ]
    with tempfile.TemporaryDirectory() as folder:
        log = FaultLog(Path(folder), 10_000_000, 2)
        for record in records:
            log.write(record)
        lines = lines_of(Path(folder))
        contents = read_log(Path(folder))
    assert len(lines) == len(records) and contents.unreadable == 0
    assert all(0x20 <= b < 0x7F for line in lines for b in line)  # printable ASCII: no line breaks
    assert contents.records == records  # every field round-trips, and no key was added
    assert [set(r) for r in contents.records] == [set(r) for r in records]


CONFIG_TEXT = """
[can]
interface = "virtual"
channel = "fuzz-faultlog"
[gps]
port = "/dev/null"
[log]
dir = "log"
freeze_frame_s = 1
[state]
dir = "state"
"""


@dataclasses.dataclass(frozen=True)
class Parts:
    """What a FaultRecorder is built from, loaded once per module (the model load is the slow part)."""

    config: Config
    model: MlpPredictor
    monitor: Monitor
    calibration: Path
    clean_records: list[dict[str, Any]]


@pytest.fixture(scope="module")
def parts(tmp_path_factory: pytest.TempPathFactory) -> Parts:
    folder = tmp_path_factory.mktemp("recorder")
    (folder / "gpsguard.toml").write_text(CONFIG_TEXT)
    config = load_config(folder / "gpsguard.toml")
    model, monitor, calibration = detector_parts(config)
    made = Parts(config, model, monitor, calibration, [])
    clean_line = "$GPRMC,120000.00,A,4806.000,N,01130.000,E,5.8,90.0,141225,,,A*00"
    _, records, _ = record_onset(made, tmp_path_factory.mktemp("clean"), [clean_line])
    return dataclasses.replace(made, clean_records=records)


VERDICT = Verdict(t_s=10.0, attack=AttackType.STOP, score=2.5, displacement_error_m=1.2, speed_error_mps=0.4,
                  epsilon_m=0.3, deviation_m=1.1, static=True, gps_speed_mps=3.0, sensor_speed_mps=0.0,
                  gps_en=(1.0, 0.5), predicted_en=(0.0, 0.0), heading_known=True)


def record_onset(parts: Parts, folder: Path,
                 nmea_lines: list[str]) -> tuple[list[bytes], list[dict[str, Any]], bytes]:
    """An onset whose epoch carries ``nmea_lines``, through the recorder: (log lines, records, .nmea)."""
    config = dataclasses.replace(parts.config, log=dataclasses.replace(parts.config.log, dir=folder))
    recorder = FaultRecorder(config, parts.model.identity, parts.calibration, parts.monitor,
                             lambda: 1_765_670_400.0)
    epoch = GpsEpoch(utc_time_s=43200.0, utc_date=None, valid=True, lat_deg=48.1, lon_deg=11.5, speed_mps=3.0,
                     course_deg=90.0, satellites=9, hdop=0.9, fix_quality=1, sentence_types=("RMC",),
                     receive_s=9.9, raw_lines=tuple(nmea_lines))
    recorder.on_nmea(epoch.raw_lines, 9.9)
    event = Event("20251214T000000Z-0000", AttackType.STOP, 10.0, 2.5)
    recorder.onset(event, VERDICT, {"gps": epoch, "t_s": 10.0})
    recorder.clear(event, VERDICT, {"gps": epoch, "t_s": 12.0})
    recorder.close()
    capture = (folder / "freeze" / f"{event.event_id}.nmea").read_bytes()
    return lines_of(folder), read_log(folder).records, capture


@settings(FUZZ, max_examples=200)
@given(st.lists(hostile, min_size=1, max_size=6))
def test_nmea_text_through_the_recorder_cannot_break_or_forge_a_record(parts: Parts,
                                                                      nmea_lines: list[str]) -> None:
    with tempfile.TemporaryDirectory() as folder:
        lines, records, capture = record_onset(parts, Path(folder), nmea_lines)
    assert len(lines) == 2 and all(0x20 <= b < 0x7F for line in lines for b in line)
    assert [r["kind"] for r in records] == ["onset", "clear"]
    assert [set(r) for r in records] == [set(r) for r in parts.clean_records]  # no injected keys
    assert records == parts.clean_records  # the records do not depend on the NMEA text at all
    # the freeze frame's NMEA capture: one CRLF-terminated printable line per received line
    captured = capture.split(b"\r\n")
    assert captured[-1] == b"" and len(captured) - 1 == len(nmea_lines)
    assert all(0x20 <= b < 0x7F for line in captured for b in line)
