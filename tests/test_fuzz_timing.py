"""Session timing fuzzed: calibrate, evaluate and train end in 0 or one line and exit 65.

Each case is a short synthetic drive whose streams are resampled the way real loggers stamp
them (receive-time jitter, GPS periods from 0.05 to 1.2 s, gaps, repeated and unsorted
rows, a GPS slower than the sensors, a logger polling everything every 140-440 ms), written
as an HDD session. A traceback reaching the user is a bug, and so is a session judged
silently: every run either succeeds or refuses with ``gpsguard <command>: ...``, one line.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gpsguard.cli import main
from gpsguard.errors import EX_DATAERR
from gpsguard_tools import hdd
from gpsguard_tools.drive import Drive
from gpsguard_tools.synth import synthesize_drive

MINUTES = 1.5


def _polled(rng: np.random.Generator, start_s: float, end_s: float, low_s: float,
            high_s: float) -> np.ndarray:
    steps = rng.uniform(low_s, high_s, int((end_s - start_s) / low_s) + 2)
    t = start_s + np.cumsum(steps)
    return t[t < end_s]


def _fixes(base: Drive, times: np.ndarray, jitter_s: float,
           rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fixes of ``base``'s track at ``times``, stamped up to ``jitter_s`` late or early."""
    lat = np.interp(times, base.gps_t_s, base.lat_deg)
    lon = np.interp(times, base.gps_t_s, base.lon_deg)
    stamped = times + rng.uniform(-jitter_s, jitter_s, times.size)
    order = np.argsort(stamped, kind="stable")  # a receiver's stamps: late ones stay in order
    return stamped[order], lat[order], lon[order]


def fuzzed_drive(seed: int) -> tuple[Drive, str]:
    """A drive with one of the timing faults, chosen and drawn from ``seed``."""
    rng = np.random.default_rng([18, seed])
    base = synthesize_drive(seed, MINUTES, "hdd-like")
    start, end = float(base.gps_t_s[0]), float(base.gps_t_s[-1])
    kind = ("jittered", "fast", "slow", "gaps", "polled", "few", "late")[seed % 7]
    drive = base
    if kind == "polled":
        speed_t = _polled(rng, start, end, 0.14, 0.44)
        yaw_t = _polled(rng, start, end, 0.14, 0.44)
        gps_t, lat, lon = _fixes(base, _polled(rng, start, end, 0.14, 0.44), 0.0, rng)
        drive = replace(base, speed_t_s=speed_t,
                        speed_kmh=np.round(np.interp(speed_t, base.speed_t_s, base.speed_kmh)),
                        yaw_t_s=yaw_t,
                        yaw_rate_dps_cw=np.interp(yaw_t, base.yaw_t_s, base.yaw_rate_dps_cw))
    else:
        period = {"jittered": 1.0, "fast": rng.uniform(0.05, 0.1), "slow": rng.uniform(1.0, 1.2),
                  "gaps": rng.uniform(0.1, 1.2), "few": 20.0, "late": 1.0}[kind]
        times = np.arange(start, end, period)
        if kind == "gaps":
            for _ in range(3):
                a = rng.uniform(start, end)
                times = times[(times < a) | (times > a + rng.uniform(2.0, 15.0))]
        if kind == "late":
            times = times[times > end - 2.0] + 30.0  # after the sensors stop
        gps_t, lat, lon = _fixes(base, times, 0.05 if kind != "fast" else 0.02, rng)
    drive = replace(drive, gps_t_s=gps_t, lat_deg=lat, lon_deg=lon, name=f"fuzz-{seed}-{kind}")
    return drive, kind


def write_session(drive: Drive, root: Path, rng: np.random.Generator) -> Path:
    """``drive`` as an HDD session, its rtk_pos.csv rows then repeated and shuffled a little."""
    session = root / drive.name
    csv_dir = hdd.write_drive(drive, session)
    path = csv_dir / "rtk_pos.csv"
    header, *rows = path.read_text().splitlines()
    for _ in range(int(rng.integers(0, 4))):  # a repeated row
        i = int(rng.integers(0, len(rows)))
        rows.insert(i, rows[i])
    for _ in range(int(rng.integers(0, 4))):  # two rows swapped
        i = int(rng.integers(0, len(rows) - 1))
        rows[i], rows[i + 1] = rows[i + 1], rows[i]
    path.write_text("\n".join([header, *rows]) + "\n")
    return session


def assert_ends_cleanly(argv: list[str], capsys: pytest.CaptureFixture[str]) -> int:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code in (0, EX_DATAERR), (argv, code, err)
    if code == EX_DATAERR:
        assert err.startswith(f"gpsguard {argv[0]}: ") and "\n" not in err, err
        assert "fuzz-" in err  # names the session
    return code


@pytest.mark.parametrize("seed", range(14))
def test_any_session_timing_ends_in_success_or_one_line(seed: int, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    drive, kind = fuzzed_drive(seed)
    session = write_session(drive, tmp_path, np.random.default_rng([18, seed, 1]))
    calibration = tmp_path / "calibration.json"
    codes = {}
    codes["calibrate"] = assert_ends_cleanly(
        ["calibrate", str(session), "--out", str(calibration), "--quiet"], capsys)
    codes["evaluate"] = assert_ends_cleanly(
        ["evaluate", str(session), "--repeats", "1", "--jobs", "1", "--quiet",
         "--attacks", "turn-by-turn", "slow-drift", "--report-dir", str(tmp_path / "r")],
        capsys)
    codes["train"] = assert_ends_cleanly(
        ["train", str(session), "--out", str(tmp_path / "m.npz"), "--epochs", "1",
         "--samples", "2000", "--quiet"], capsys)
    if kind in ("few", "late"):
        assert codes == {"calibrate": EX_DATAERR, "evaluate": EX_DATAERR, "train": EX_DATAERR}
    if kind in ("jittered", "slow", "polled"):  # judged, and trained on: every window
        assert (codes["evaluate"], codes["train"]) == (0, 0)  # between fixes ≤ 1.2 s apart
