"""The real-capture test fixture, derived from one comma2k19 segment of a 2017 Toyota RAV4.

``convert`` reads the segment's NumPy arrays (see the source folder's README.md) and the
opendbc Toyota DBC and writes a small, self-contained fixture: a candump log of the SPEED
(0xB4) and KINEMATICS (0x24) frames of bus 0, NMEA (GGA + RMC, 10 Hz) generated from the
u-blox fixes, the two messages' DBC subset, the two MIT licences, a README and reference
values (``expected.json``). Only this converter reads the source folder; tests and the
product read the fixture.

Time base: every ``*_t`` array of the segment counts seconds on the logger's monotonic clock.
The u-blox fixes also carry their UTC time, so ``utc_offset_us`` (the median over the fixes of
UTC minus receive time) maps the monotonic clock to UTC; CAN frames are written at
``t + offset``, which puts CAN and GPS on one time base (UTC seconds since 1970).
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
from cantools.database.can import Database

from gpsguard_tools.nmea_writer import format_gga, format_rmc

SEGMENT = "Example_1/b0c9d2329ad1606b|2018-08-02--08-34-47/40"
BUS = 0
"""The vehicle (powertrain) bus of the comma2k19 logger."""
CHANNEL = "can0"
MESSAGES = {0xB4: ("SPEED", "SPEED"), 0x24: ("KINEMATICS", "YAW_RATE")}
"""Frame id → (DBC message, signal) kept in the fixture."""
SAMPLES_PER_ID = 10
TALKER = "GN"
MINUTE_DECIMALS = 6
"""NMEA minutes to 1e-6' (≤ 1 mm): the u-blox positions have 1e-7° (~1 cm)."""
FILES = ("rav4.log", "rav4.nmea", "toyota_subset.dbc", "LICENSE", "README.md", "expected.json")
_FIX_COLUMNS = ("lat_deg", "lon_deg", "speed_mps", "utc_ms", "altitude_m", "bearing_deg")
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


@dataclass(frozen=True)
class Source:
    """The arrays of the segment that the fixture is made from."""

    can_t_s: np.ndarray
    """Receive time of every raw frame (s, monotonic)."""
    can_bus: np.ndarray
    can_id: np.ndarray
    can_data: np.ndarray
    """(n, 8) uint8 payloads: the ``|S8`` field's bytes, trailing zeros included."""
    logger_speed_t_s: np.ndarray
    logger_speed_mps: np.ndarray
    """The logger's own decoded vehicle speed (m/s) and its times (s, monotonic)."""
    fix_t_s: np.ndarray
    fixes: np.ndarray
    """(n, 6) u-blox fixes, columns as in ``_FIX_COLUMNS``."""


@dataclass(frozen=True)
class FixtureSummary:
    """What ``convert`` wrote."""

    out_dir: Path
    frames_by_id: dict[int, int]
    fixes: int
    utc_offset_us: int
    """UTC minus monotonic clock (µs)."""
    first_frame_utc_s: float
    last_frame_utc_s: float
    file_bytes: dict[str, int]


def load_source(source_dir: Path) -> Source:
    """The segment's arrays from ``source_dir`` (file names as in its README.md)."""
    def array(name: str) -> np.ndarray:
        return np.load(source_dir / f"{name}.npy", allow_pickle=False)

    data = array("CAN_raw_can_data")
    if data.dtype != np.dtype("S8"):
        raise ValueError(f"CAN_raw_can_data: expected |S8 payloads, got {data.dtype}")
    # Indexing an |S8 array strips trailing NUL bytes; the raw buffer keeps all eight.
    payloads = np.ascontiguousarray(data).view(np.uint8).reshape(-1, 8)
    return Source(can_t_s=array("CAN_raw_can_t"), can_bus=array("CAN_raw_can_src"),
                  can_id=array("CAN_raw_can_address"), can_data=payloads,
                  logger_speed_t_s=array("CAN_speed_t"),
                  logger_speed_mps=array("CAN_speed_value").reshape(-1),
                  fix_t_s=array("GNSS_live_gnss_ublox_t").reshape(-1),
                  fixes=array("GNSS_live_gnss_ublox_value"))


def utc_offset_us(fix_t_s: np.ndarray, fix_utc_ms: np.ndarray) -> int:
    """UTC minus monotonic time (µs): the median over the fixes of UTC time minus receive time."""
    return round(float(np.median(fix_utc_ms / 1000.0 - fix_t_s)) * 1e6)


def toyota_checksum(frame_id: int, data: bytes) -> int:
    """Toyota's frame checksum (last byte): id bytes + length + every byte but the last, mod 256."""
    return ((frame_id & 0xFF) + (frame_id >> 8) + len(data) + sum(data[:-1])) & 0xFF


def kept_frames(source: Source) -> np.ndarray:
    """Indices, in receive order, of the bus-0 frames with a kept id."""
    mask = (source.can_bus == BUS) & np.isin(source.can_id, list(MESSAGES))
    return np.flatnonzero(mask)


def frame_times_us(source: Source, indices: np.ndarray, offset_us: int) -> np.ndarray:
    """Receive times of the frames as integer UTC microseconds."""
    return np.round(source.can_t_s[indices] * 1e6).astype(np.int64) + offset_us


def write_candump(path: Path, times_us: np.ndarray, ids: np.ndarray, payloads: np.ndarray) -> None:
    """A candump ``-L`` log on ``CHANNEL`` (python-can's writer), one received 8-byte frame per line."""
    writer = can.CanutilsLogWriter(path, channel=CHANNEL)
    try:
        for time_us, frame_id, data in zip(times_us, ids, payloads, strict=True):
            writer.on_message_received(can.Message(
                timestamp=int(time_us) / 1e6, arbitration_id=int(frame_id), is_extended_id=False,
                data=bytes(data), is_rx=True))
    finally:
        writer.stop()


def fix_datetime(utc_ms: float) -> datetime:
    """The fix's UTC time as an aware datetime (ms resolution)."""
    return _EPOCH + timedelta(milliseconds=int(utc_ms))


def nmea_time_of_day_s(utc_ms: float) -> float:
    """The hhmmss.ss of a fix's sentences as UTC seconds of day (NMEA keeps 10 ms)."""
    return round(int(utc_ms) / 10) * 10 % 86_400_000 / 1000.0


def nmea_text(fixes: np.ndarray) -> str:
    """RMC then GGA (u-blox order) per fix, talker ``TALKER``, CRLF line endings."""
    lines = []
    for lat, lon, speed, utc_ms, altitude, bearing in fixes.tolist():
        utc = fix_datetime(utc_ms)
        lines.append(format_rmc(utc, lat, lon, speed, bearing % 360.0, talker=TALKER,
                                minute_decimals=MINUTE_DECIMALS))
        # The data set has no satellite count or HDOP: HDOP is left empty, the count is a placeholder.
        lines.append(format_gga(utc, lat, lon, hdop=None, altitude_m=altitude, talker=TALKER,
                                minute_decimals=MINUTE_DECIMALS))
    return "".join(lines)


_STATEMENT_ID = re.compile(r"^(?:CM_ (?:BO_|SG_)|BA_ \"[^\"]*\" (?:BO_|SG_)|VAL_|SIG_VALTYPE_) (\d+) ")
_KEPT_GLOBAL = ("BA_DEF_ ", "BA_DEF_DEF_ ")


def extract_dbc(text: str, frame_ids: Sequence[int], note: str) -> str:
    """The DBC ``text`` with only the messages ``frame_ids``, their statements, and ``note`` as CM_."""
    lines = text.splitlines()
    first_message = next(i for i, line in enumerate(lines) if line.startswith("BO_ "))
    header = lines[:first_message]
    blocks: list[str] = []
    statements: list[str] = []
    nodes: set[str] = set()
    keep = False
    for line in lines[first_message:]:
        if line.startswith("BO_ "):
            keep = int(line.split()[1]) in frame_ids
            if keep:
                nodes.add(line.split()[-1])
                blocks.append(line)
        elif line.startswith(" SG_"):
            if keep:
                nodes.update(line.split('"')[-1].split(","))
                blocks.append(line)
        elif (match := _STATEMENT_ID.match(line)) and int(match[1]) in frame_ids:
            if not line.rstrip().endswith(";"):
                raise ValueError(f"multi-line DBC statement not supported: {line[:60]!r}")
            statements.append(line)
        elif line.startswith(_KEPT_GLOBAL):
            statements.append(line)
        elif not line.strip():
            if keep:
                blocks.append("")
            keep = False
    nodes = {n.strip() for n in nodes} - {"", "Vector__XXX"}
    header = [f"BU_: {' '.join(sorted(nodes))}" if line.startswith("BU_:") else line for line in header]
    while blocks and not blocks[-1]:
        blocks.pop()
    out = [*header, *blocks, "", "", f'CM_ "{note}";', *statements]
    return "\n".join(out).rstrip() + "\n"


def check_subset(subset: Database, original: Database, frame_ids: Sequence[int]) -> None:
    """The subset holds exactly ``frame_ids``, each defined as in the original; ValueError if not."""
    if sorted(m.frame_id for m in subset.messages) != sorted(frame_ids):
        raise ValueError(f"subset DBC has messages {[m.name for m in subset.messages]}")
    for frame_id in frame_ids:
        ours, theirs = subset.get_message_by_frame_id(frame_id), original.get_message_by_frame_id(frame_id)
        if (ours.name, ours.length, _signals(ours)) != (theirs.name, theirs.length, _signals(theirs)):
            raise ValueError(f"subset DBC message {ours.name} differs from the original")


def _signals(message: Any) -> list[tuple[Any, ...]]:
    return [(s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.minimum,
             s.maximum, s.unit) for s in message.signals]


def _nearest(times: np.ndarray, at: float) -> int:
    """Index of the element of sorted ``times`` nearest to ``at``."""
    i = int(np.clip(np.searchsorted(times, at), 1, len(times) - 1))
    return i - 1 if at - times[i - 1] <= times[i] - at else i


def _chosen(values: np.ndarray) -> list[int]:
    """Evenly spaced positions plus those of the smallest and largest value: ``SAMPLES_PER_ID``."""
    spaced = np.linspace(0, len(values) - 1, SAMPLES_PER_ID - 2).round().astype(int).tolist()
    chosen = set(spaced) | {int(np.argmin(values)), int(np.argmax(values))}
    extra = (i for i in range(len(values)) if i not in chosen)
    while len(chosen) < SAMPLES_PER_ID:
        chosen.add(next(extra))
    return sorted(chosen)


def _fix_record(row: np.ndarray, index: int) -> dict[str, Any]:
    record: dict[str, Any] = {"index": index, **dict(zip(_FIX_COLUMNS, row.tolist(), strict=True))}
    record["utc_ms"] = int(record["utc_ms"])
    record["utc"] = fix_datetime(record["utc_ms"]).isoformat(timespec="milliseconds")
    record["nmea_time_of_day_s"] = nmea_time_of_day_s(record["utc_ms"])
    return record


def expected_values(source: Source, db: Database, indices: np.ndarray, times_us: np.ndarray,
                    offset_us: int) -> dict[str, Any]:
    """Reference values for the tests: chosen frames decoded by cantools, counts, fixes, time base."""
    ids = source.can_id[indices]
    samples: dict[str, list[dict[str, Any]]] = {}
    ratios: list[float] = []
    for frame_id, (message, signal) in MESSAGES.items():
        lines = np.flatnonzero(ids == frame_id)
        values = np.array([_physical(db, frame_id, bytes(source.can_data[indices[i]]), signal)
                           for i in lines])
        records = []
        for k in _chosen(values):
            line = int(lines[k])
            record = {"line": line, "timestamp": int(times_us[line]) / 1e6,
                      "data": bytes(source.can_data[indices[line]]).hex().upper(),
                      "signal": signal, "value": float(values[k]),
                      "unit": db.get_message_by_frame_id(frame_id).get_signal_by_name(signal).unit}
            if message == "SPEED":
                record.update(_logger_speed(source, float(source.can_t_s[indices[line]])))
            records.append(record)
        samples[message] = records
        if message == "SPEED":
            ratios = [v / 3.6 / source.logger_speed_mps[_nearest(source.logger_speed_t_s, t)]
                      for v, t in zip(values, source.can_t_s[indices[lines]], strict=True)]
    spread_s = source.fixes[:, 3] / 1000.0 - source.fix_t_s - offset_us / 1e6
    return {
        "segment": SEGMENT,
        "time_base": {"utc_offset_s": offset_us / 1e6,
                      "fix_offset_spread_s": [round(float(spread_s.min()), 6),
                                              round(float(spread_s.max()), 6)]},
        "frames": {"count_by_id": {f"0x{i:03X}": int((ids == i).sum()) for i in MESSAGES},
                   "first_timestamp": int(times_us[0]) / 1e6, "last_timestamp": int(times_us[-1]) / 1e6},
        "samples": samples,
        "speed_vs_logger_ratio": {"median": float(np.median(ratios)), "min": float(np.min(ratios)),
                                  "max": float(np.max(ratios))},
        "fixes": {"count": len(source.fixes), "talker": TALKER, "sentences": ["RMC", "GGA"],
                  "first": _fix_record(source.fixes[0], 0),
                  "last": _fix_record(source.fixes[-1], len(source.fixes) - 1),
                  "samples": [_fix_record(source.fixes[i], int(i)) for i in
                              np.linspace(0, len(source.fixes) - 1, SAMPLES_PER_ID).round().astype(int)]},
    }


def _physical(db: Database, frame_id: int, data: bytes, signal: str) -> float:
    """The physical value of ``signal`` in the frame, in the DBC's unit (choices not applied)."""
    decoded = db.get_message_by_frame_id(frame_id).decode(data, decode_choices=False)
    value = decoded.get(signal) if isinstance(decoded, dict) else None
    if not isinstance(value, int | float):
        raise ValueError(f"0x{frame_id:03X} {signal}: not a number: {value!r}")
    return float(value)


def _logger_speed(source: Source, t_s: float) -> dict[str, float]:
    """The logger's decoded speed nearest to monotonic time ``t_s``, and how far away it is (s)."""
    i = _nearest(source.logger_speed_t_s, t_s)
    return {"logger_speed_mps": float(source.logger_speed_mps[i]),
            "logger_dt_s": round(float(source.logger_speed_t_s[i]) - t_s, 6)}


def readme_text(expected: dict[str, Any], frames: int, dbc_name: str) -> str:
    """The fixture's README.md: provenance, what was extracted and how, the time base, counts."""
    counts = expected["frames"]["count_by_id"]
    time_base, fixes, ratio = expected["time_base"], expected["fixes"], expected["speed_vs_logger_ratio"]
    lo, hi = (1000 * s for s in time_base["fix_offset_spread_s"])
    return f"""# comma2k19 RAV4: 60 s of real CAN and GPS (gpsguard test fixture)

Derived by `tools/gpsguard_tools/comma2k19.py` from the public comma2k19 data set (MIT), segment
`{expected["segment"]}`: a 2017 Toyota RAV4 on I-280, a highway stretch at 8-20 m/s.
Generated, not edited by hand: regenerate it (byte for byte) with

    .venv/bin/python -m gpsguard_tools.comma2k19 SOURCE_DIR DBC tests/data/comma2k19-rav4

where SOURCE_DIR holds the segment's arrays (`CAN_raw_can_t.npy`, ...; on the project's machines
`shared/data/comma2k19-rav4`) and DBC is opendbc's `{dbc_name}` (`shared/data/dbc/`, with its
`LICENSE-opendbc` beside it). `gpsguard fixture SOURCE_DIR DBC OUT_DIR` does the same.

- `rav4.log`: candump `-L` log, channel `{CHANNEL}`, written by python-can's `CanutilsLogWriter`:
  the {frames} frames of bus {BUS} with id 0x0B4 `SPEED` ({counts["0x0B4"]}, ~41 Hz) or
  0x024 `KINEMATICS` ({counts["0x024"]}, ~83 Hz), in receive order.
- `rav4.nmea`: the {fixes["count"]} u-blox fixes (10 Hz) as NMEA, RMC then GGA per fix, talker {TALKER}, CRLF.
- `toyota_subset.dbc`: the `SPEED` and `KINEMATICS` messages of `{dbc_name}`, unchanged, with
  the DBC header they need.
- `LICENSE`: the MIT licences of comma2k19 and opendbc.
- `expected.json`: reference values for `tests/test_toyota_fixture.py` (below).

## How it was extracted

- **Frames.** Every raw frame of bus {BUS} whose id is 0x0B4 or 0x024; all other ids and buses are
  dropped. The data set stores payloads as 8-byte `|S8` fields (NumPy hides their trailing zero
  bytes); the full 8 bytes are written, DLC 8, as both messages are in the DBC. Every SPEED
  frame passes Toyota's checksum (last byte), so the payloads are intact.
- **Time base.** All `*_t` arrays of the segment count seconds on the logger's monotonic clock.
  The u-blox fixes carry UTC (ms) too, so the offset UTC - monotonic is taken as the median over
  the {fixes["count"]} fixes of `UTC_ms / 1000 - ublox_t`: **{time_base["utc_offset_s"]:.6f} s**
  (per fix it lies {lo:+.1f} … {hi:+.1f} ms from that: the jitter of the receive latency).
  Each frame is written at `round(t, 1 µs) + offset`, so the candump times are UTC seconds since 1970
  and share one time base with the NMEA's UTC: first frame {expected["frames"]["first_timestamp"]:.6f},
  last {expected["frames"]["last_timestamp"]:.6f}. A fix therefore sits where the logger received
  it relative to the CAN frames; the receiver's own latency is not removed.
- **NMEA.** `nmea_writer.format_rmc` / `format_gga` per fix with the fix's UTC (NMEA keeps 10 ms:
  the source's `…99` ms become whole tenths), latitude and longitude to 1e-6 minute (< 2 mm),
  speed (m/s → knots) and bearing. The data set has no satellite count or HDOP: HDOP is left empty,
  the satellite count (12) is a placeholder; GGA altitude is the fix's altitude.
- **DBC.** The two messages' lines (and their statements) copied verbatim; `BU_` lists only the
  node they use; a `CM_` comment names the source and its licence.

## Reference values (`expected.json`)

For 10 frames of each id (evenly spaced, plus the smallest and largest value): line in `rav4.log`,
timestamp, payload, and the signal's physical value decoded by cantools from the full
`{dbc_name}`; for SPEED also the logger's own decoded speed (`CAN_speed_value`, m/s) nearest in
time. Frame counts, the time-base offset, the first and last fix and 10 evenly spaced fixes.

Note: the logger's `CAN_speed_value` is the mean of the four wheel speeds (`WHEEL_SPEEDS`, 0x0AA),
not `SPEED`. `SPEED` (the dash speed) reads {100 * (ratio["median"] - 1):.1f} % higher (ratio
{ratio["min"]:.4f} … {ratio["max"]:.4f} over all frames), so the two agree to a few percent, not to 0.05 m/s.
"""


def convert(source_dir: Path, dbc_path: Path, out_dir: Path) -> FixtureSummary:
    """Write the fixture (``FILES``) into ``out_dir`` from the segment and the opendbc Toyota DBC."""
    source = load_source(source_dir)
    original = cantools.database.load_file(dbc_path, strict=False)
    if not isinstance(original, Database):
        raise ValueError(f"{dbc_path} is not a DBC")
    out_dir.mkdir(parents=True, exist_ok=True)
    offset_us = utc_offset_us(source.fix_t_s, source.fixes[:, 3])
    indices = kept_frames(source)
    times_us = frame_times_us(source, indices, offset_us)
    speed_rows = source.can_data[indices[source.can_id[indices] == 0xB4]]
    bad = sum(toyota_checksum(0xB4, bytes(row)) != row[7] for row in speed_rows)
    if bad:
        raise ValueError(f"{bad} SPEED frames fail the Toyota checksum: payloads are not intact")

    write_candump(out_dir / "rav4.log", times_us, source.can_id[indices], source.can_data[indices])
    (out_dir / "rav4.nmea").write_bytes(nmea_text(source.fixes).encode("ascii"))
    note = (f"Subset of opendbc's {dbc_path.name} (SPEED, KINEMATICS) for gpsguard's tests. "
            "opendbc: Copyright (c) 2020, Comma.ai, Inc., MIT licence: see LICENSE beside this file.")
    subset_path = out_dir / "toyota_subset.dbc"
    subset_path.write_text(extract_dbc(dbc_path.read_text(), list(MESSAGES), note))
    subset = cantools.database.load_file(subset_path, strict=False)
    assert isinstance(subset, Database)
    check_subset(subset, original, list(MESSAGES))
    licences = [(source_dir / "LICENSE").read_text(), (dbc_path.parent / "LICENSE-opendbc").read_text()]
    (out_dir / "LICENSE").write_text(
        "comma2k19 (the drive: CAN frames, u-blox fixes)\n\n" + licences[0].strip() + "\n\n"
        + "-" * 72 + "\n\nopendbc (toyota_2017.dbc, of which toyota_subset.dbc is a part)\n\n"
        + licences[1].strip() + "\n")
    expected = expected_values(source, original, indices, times_us, offset_us)
    (out_dir / "expected.json").write_text(json.dumps(expected, indent=1) + "\n")
    (out_dir / "README.md").write_text(readme_text(expected, len(indices), dbc_path.name))
    return FixtureSummary(out_dir=out_dir,
                          frames_by_id={i: int((source.can_id[indices] == i).sum()) for i in MESSAGES},
                          fixes=len(source.fixes), utc_offset_us=offset_us,
                          first_frame_utc_s=int(times_us[0]) / 1e6,
                          last_frame_utc_s=int(times_us[-1]) / 1e6,
                          file_bytes={name: (out_dir / name).stat().st_size for name in FILES})


if __name__ == "__main__":
    import argparse
    import sys

    from gpsguard_tools.commands import fixture

    cli = argparse.ArgumentParser(prog="python -m gpsguard_tools.comma2k19",
                                  description="derive the real-capture test fixture from comma2k19")
    fixture.add_arguments(cli)
    sys.exit(fixture.run(cli.parse_args()))
