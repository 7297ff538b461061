"""Position quantization: the coarsest decimal grid (of degrees or of minutes) a track's
positions sit on, told apart from NMEA's own minute decimals, robust to a few off-grid
fixes, and no claim at all from a handful of distinct positions or a standstill."""

from __future__ import annotations

import contextlib
import io
import json
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gpsguard.cli import main
from gpsguard.quantization import MIN_DISTINCT, Grid, position_steps
from gpsguard_tools import hdd
from gpsguard_tools.nmea_writer import format_gga, format_rmc
from gpsguard_tools.position_steps import drive_position_steps
from gpsguard_tools.position_steps import main as position_steps_main
from gpsguard_tools.synth import synthesize_drive

DATA = Path(__file__).parent / "data"
LAT0_DEG, LON0_DEG = 48.2, 16.37
"""Where 1e-4° is 11.1 m north and 7.4 m east."""


def _track(n: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A 1 Hz car track (~14 m/s, winding), degrees, not quantized."""
    rng = np.random.default_rng(seed)
    course = np.cumsum(rng.normal(0.0, 0.1, n))
    north_m = np.cumsum(14.0 * np.cos(course)) + rng.normal(0.0, 3.0, n)
    east_m = np.cumsum(14.0 * np.sin(course)) + rng.normal(0.0, 3.0, n)
    lat = LAT0_DEG + north_m / 111_317.0
    lon = LON0_DEG + east_m / (111_317.0 * np.cos(np.radians(LAT0_DEG)))
    return lat, lon


def _rounded(x: np.ndarray, step_deg: float) -> np.ndarray:
    return np.round(x / step_deg) * step_deg


def test_positions_to_four_decimals_of_a_degree_are_steps_of_11_m_north_7_m_east() -> None:
    lat, lon = _track(300)
    steps = position_steps(_rounded(lat, 1e-4), _rounded(lon, 1e-4))
    assert steps.lat == steps.lon == Grid(4, minutes=False)
    assert steps.lat_step_deg == pytest.approx(1e-4)
    assert steps.north_m == pytest.approx(11.13, abs=0.01)
    assert steps.east_m == pytest.approx(7.42, abs=0.01)
    assert steps.text() == "positions in steps of 1e-4°: 11.1 m north, 7.4 m east"


def test_an_unquantized_track_is_on_no_grid() -> None:
    lat, lon = _track(300)
    steps = position_steps(lat, lon)
    assert steps.lat is None and steps.lon is None and steps.text() is None
    assert steps.distinct == (300, 300)


@pytest.mark.parametrize("decimals", [2, 3, 5])
def test_each_decimal_of_a_degree_is_told_apart(decimals: int) -> None:
    lat, lon = _track(2000)
    steps = position_steps(_rounded(lat, 10.0 ** -decimals), _rounded(lon, 10.0 ** -decimals))
    assert steps.lat == steps.lon == Grid(decimals, minutes=False)


def test_a_few_off_grid_fixes_do_not_hide_the_grid() -> None:
    lat, lon = _track(300)
    lat, lon = _rounded(lat, 1e-4), _rounded(lon, 1e-4)
    lat[::50] += 3.3e-6  # 6 corrupt or interpolated fixes of 300
    steps = position_steps(lat, lon)
    assert steps.lat == steps.lon == Grid(4, minutes=False)
    # float rounding of a unit conversion (degrees → radians → degrees) does not hide it either
    steps = position_steps(np.degrees(np.radians(lat)), np.degrees(np.radians(lon)))
    assert steps.lat == steps.lon == Grid(4, minutes=False)


def test_a_handful_of_fixes_or_a_standstill_makes_no_claim() -> None:
    lat, lon = _track(MIN_DISTINCT - 1)
    assert position_steps(_rounded(lat, 1e-4), _rounded(lon, 1e-4)).text() is None
    standing = np.full(600, LAT0_DEG), np.full(600, LON0_DEG)
    assert position_steps(*standing).text() is None
    # standing, the quantized position flickering between three grid points
    rng = np.random.default_rng(1)
    flicker = LAT0_DEG + 1e-4 * rng.integers(-1, 2, 600)
    assert position_steps(flicker, np.full(600, LON0_DEG)).text() is None
    assert position_steps([], []).text() is None


def test_nmea_four_minute_decimals_are_the_formats_resolution_on_a_real_receiver() -> None:
    # B&G Zeus² 9, from gpsd's regression logs: ddmm.mmmm
    out = _gps_check_json(DATA / "gpsd" / "bundg_zeus_9.nmea")
    steps = out["position_steps"]
    assert steps["lat_grid"] == steps["lon_grid"] == "1e-4′"
    assert steps["north_m"] == pytest.approx(0.185, abs=0.001)
    assert steps["text"] == ("positions in steps of 1e-4′: 0.19 m north, 0.11 m east (NMEA's 4 "
                             "decimals of a minute: the format's resolution, not a coarse receiver)")


def test_a_real_receiver_with_a_handful_of_distinct_positions_gets_no_claim() -> None:
    # Rayming TripNav 204, standing: 3 minute decimals, 4 distinct latitudes
    assert _gps_check_json(DATA / "gpsd" / "tn204.nmea")["position_steps"] is None


def test_u_blox_fixes_written_to_six_minute_decimals_keep_their_1e_7_degree_grid() -> None:
    # comma2k19's u-blox positions are integers of 1e-7°; 6 minute decimals hold them exactly
    steps = _gps_check_json(DATA / "comma2k19-rav4" / "rav4.nmea")["position_steps"]
    assert steps["lat_grid"] == steps["lon_grid"] == "1e-7°"
    assert steps["text"].endswith("(the format's resolution, not a coarse receiver)")


def test_gps_check_reports_a_logger_that_rounds_to_four_decimals_of_a_degree(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lat, lon = _track(60)
    start = datetime(2026, 12, 21, 12, 0, tzinfo=UTC)
    capture = tmp_path / "rounded.nmea"
    capture.write_text("".join(
        format_rmc(start + timedelta(seconds=k), a, b, 14.0, 0.0) + format_gga(
            start + timedelta(seconds=k), a, b)
        for k, (a, b) in enumerate(zip(_rounded(lat, 1e-4), _rounded(lon, 1e-4), strict=True))))
    assert main(["gps-check", str(capture)]) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[3] == ("positions in steps of 1e-4°: 11.1 m north, 7.4 m east; in the error "
                       "model: σ = q/√12 = 3.21 m north, 2.14 m east per fix")
    # the same receiver unrounded: no line about steps
    capture.write_text("".join(
        format_rmc(start + timedelta(seconds=k), a, b, 14.0, 0.0)
        for k, (a, b) in enumerate(zip(lat, lon, strict=True))))
    assert main(["gps-check", str(capture)]) == 0
    assert not any("steps" in line for line in capsys.readouterr().out.splitlines())


def test_an_hdd_session_rounded_to_four_decimals_shows_its_grid(tmp_path: Path) -> None:
    drive = synthesize_drive(2, 1.0, "consumer")
    assert drive_position_steps(drive).text() is None
    drive.lat_deg, drive.lon_deg = _rounded(drive.lat_deg, 1e-4), _rounded(drive.lon_deg, 1e-4)
    read, _ = hdd.read_drive(hdd.write_drive(drive, tmp_path / "s"))
    steps = drive_position_steps(read)
    assert steps.lat == steps.lon == Grid(4, minutes=False)


def test_the_command_prints_each_sessions_grid(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    drive = synthesize_drive(2, 1.0, "consumer", name="raw")
    hdd.write_drive(drive, tmp_path / "raw")
    drive.lat_deg, drive.lon_deg = _rounded(drive.lat_deg, 1e-4), _rounded(drive.lon_deg, 1e-4)
    drive.name = "rounded"
    hdd.write_drive(drive, tmp_path / "rounded")
    assert position_steps_main([str(tmp_path / "raw"), str(tmp_path / "rounded")]) == 0
    raw, rounded = capsys.readouterr().out.splitlines()
    assert raw.startswith("raw: positions not quantized (on no grid of 1 cm or coarser) [")
    assert rounded.startswith("rounded: positions in steps of 1e-4°: 11.1 m north, ")
    assert position_steps_main([str(tmp_path / "missing")]) == 66


def _gps_check_json(path: Path) -> dict[str, Any]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["gps-check", str(path), "--json"]) == 0
    result: dict[str, Any] = json.loads(out.getvalue())
    return result
