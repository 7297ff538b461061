"""The ``phone`` synthetic profile: a 1 Hz receiver whose own filter smooths and lags its fixes,
a MEMS gyro, and drives as a logger records them (receive-time jitter, 1e-4° positions).

The ranges asserted here are the ones in docs/synthetic-drives.md, written out again on purpose.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gpsguard import cli
from gpsguard.core.geo import EARTH_RADIUS_M
from gpsguard.nmea import NmeaReader
from gpsguard_tools import hdd
from gpsguard_tools.drive import Drive
from gpsguard_tools.jitter import at_rate
from gpsguard_tools.replay import nmea_epoch, receiver_output
from gpsguard_tools.synth import _simulate_truth, as_logged, synthesize_drive

F64 = np.ndarray
SEED = 21


@pytest.fixture(scope="module")
def phone_drive() -> Drive:
    return synthesize_drive(SEED, 20.0, "phone")


def _truth_at_fixes(drive: Drive, seed: int, minutes: float) -> tuple[np.ndarray, F64, F64]:
    """Truth indices of the fixes, and the fixes' east and north error (m) against the truth."""
    track = _simulate_truth(seed, minutes)
    index = np.round(drive.gps_t_s * 100).astype(np.int64) - track.start.start_cs
    lat, lon = track.lat_deg[index], track.lon_deg[index]
    north = np.radians(drive.lat_deg - lat) * EARTH_RADIUS_M
    east = np.radians(drive.lon_deg - lon) * EARTH_RADIUS_M * np.cos(np.radians(lat))
    return index, east, north


def _fix_speed_mps(drive: Drive) -> F64:
    """Speed between consecutive fixes (m/s)."""
    north = np.radians(drive.lat_deg) * EARTH_RADIUS_M
    east = np.radians(drive.lon_deg) * EARTH_RADIUS_M * np.cos(np.radians(drive.lat_deg[0]))
    return np.hypot(np.diff(east), np.diff(north)) / np.diff(drive.gps_t_s)


def _pull_away_lag_mps(drive: Drive, seed: int) -> float:
    """Mean of (true speed − GPS speed) over fix intervals while pulling away from a stop."""
    truth = _simulate_truth(seed, 20.0).truth
    index, _, _ = _truth_at_fixes(drive, seed, 20.0)
    true_mps = (truth.speed_mps[index][1:] + truth.speed_mps[index][:-1]) / 2
    accel = truth.accel_mps2[index][1:]
    pulling = (true_mps > 3.0) & (true_mps < 8.0) & (accel > 0.8)
    assert pulling.sum() >= 10
    return float(np.mean(true_mps[pulling] - _fix_speed_mps(drive)[pulling]))


def test_phone_fixes_come_once_a_second_on_whole_seconds(phone_drive: Drive) -> None:
    assert phone_drive.metadata["sensor_errors"]["gps"]["rate_hz"] == 1
    assert np.all(np.abs(phone_drive.gps_t_s - np.round(phone_drive.gps_t_s)) < 1e-9)
    assert np.allclose(np.diff(phone_drive.gps_t_s), 1.0)
    assert phone_drive.gps_t_s.size == pytest.approx(1200, abs=1)


def test_phone_error_is_metres_and_wanders_slowly(phone_drive: Drive) -> None:
    _, east, north = _truth_at_fixes(phone_drive, SEED, 20.0)
    rms_m = float(np.sqrt(np.mean(east**2 + north**2)))
    assert 2.0 <= rms_m <= 15.0
    for axis in (east, north):
        centred = axis - axis.mean()
        lag5 = float(np.dot(centred[5:], centred[:-5]) / np.dot(centred, centred))
        assert lag5 > 0.7  # correlated over tens of seconds, not white
        # smooth from one fix to the next: a small fraction of its size
        assert np.std(np.diff(axis)) < 0.2 * np.std(axis)


def test_phone_gps_speed_lags_the_car_when_pulling_away(phone_drive: Drive) -> None:
    assert _pull_away_lag_mps(phone_drive, SEED) > 0.3
    # the consumer receiver's fixes of the same drive, taken once a second: no filter, no lag
    consumer = at_rate(synthesize_drive(SEED, 20.0, "consumer"), 1.0)
    assert abs(_pull_away_lag_mps(consumer, SEED)) < 0.15


def test_phone_draws_lie_in_documented_ranges() -> None:
    for seed in range(12):
        errors = synthesize_drive(seed, 1.0, "phone").metadata["sensor_errors"]
        gps, yaw = errors["gps"], errors["yaw_rate"]
        assert gps["profile"] == "phone" and gps["rate_hz"] == 1
        assert 3.0 <= gps["horizontal_sigma_m"] <= 10.0
        assert gps["markov_sigma_m"] == pytest.approx(gps["horizontal_sigma_m"] / np.sqrt(2))
        assert 20.0 <= gps["markov_tau_s"] <= 90.0
        assert 0.2 <= gps["white_sigma_m"] <= 0.6
        assert 0.3 <= gps["filter_alpha"] <= 0.5
        assert 0.6 <= gps["hdop"] <= 2.0 and 6 <= gps["satellites"] <= 14
        assert 0.2 <= abs(yaw["bias_dps"]) <= 2.0
        assert 0.05 <= yaw["drift_sigma_dps"] <= 0.3
        assert 60.0 <= yaw["drift_tau_s"] <= 300.0
        assert 0.1 <= yaw["noise_sigma_dps"] <= 0.5
        assert 0.01 <= abs(yaw["scale_error"]) <= 0.03


def test_phone_gyro_bias_shows_at_standstill(phone_drive: Drive) -> None:
    yaw = phone_drive.metadata["sensor_errors"]["yaw_rate"]
    stop = next(s for s in phone_drive.metadata["stops"] if s["duration_s"] >= 10.0)
    still = (phone_drive.yaw_t_s > stop["start_unix_s"]) & (phone_drive.yaw_t_s < stop["end_unix_s"])
    mean_dps = float(phone_drive.yaw_rate_dps_cw[still].mean())
    assert abs(mean_dps - yaw["bias_dps"]) < 3.0 * yaw["drift_sigma_dps"] + 0.05
    assert np.std(phone_drive.yaw_rate_dps_cw[still]) == pytest.approx(yaw["noise_sigma_dps"],
                                                                        rel=0.2)


def test_phone_shares_the_route_and_speedometer_not_the_gyro() -> None:
    consumer, phone = synthesize_drive(8, 3.0, "consumer"), synthesize_drive(8, 3.0, "phone")
    assert np.array_equal(consumer.speed_kmh, phone.speed_kmh)
    assert np.array_equal(consumer.yaw_t_s, phone.yaw_t_s)
    assert not np.array_equal(consumer.yaw_rate_dps_cw, phone.yaw_rate_dps_cw)
    assert consumer.metadata["segments"] == phone.metadata["segments"]


def test_as_logged_jitters_receive_times_and_rounds_positions() -> None:
    drive = synthesize_drive(9, 5.0, "phone")
    logged = as_logged(drive, jitter_max_s=0.05, quantum_deg=1e-4)
    offset_s = logged.gps_t_s - drive.gps_t_s
    assert np.all(np.abs(offset_s) <= 0.05 + 1e-9) and np.std(offset_s) > 0.01
    assert np.all(np.diff(logged.gps_t_s) > 0.0)
    for values in (logged.lat_deg, logged.lon_deg):
        steps = values / 1e-4
        assert np.allclose(steps, np.round(steps), atol=1e-6)
    assert logged.metadata["position_quantum_deg"] == 1e-4
    assert logged.metadata["receive_times"][-1]["max_s"] == 0.05
    again = as_logged(drive, jitter_max_s=0.05, quantum_deg=1e-4)
    assert np.array_equal(again.gps_t_s, logged.gps_t_s)
    assert as_logged(drive) is drive


def test_phone_receiver_writes_gga_with_its_hdop_and_no_gst() -> None:
    drive = synthesize_drive(9, 1.0, "phone")
    gps = drive.metadata["sensor_errors"]["gps"]
    receiver = receiver_output(drive)
    assert (receiver.fix_quality, receiver.sigma_m) == (1, None)
    assert (receiver.hdop, receiver.satellites) == (gps["hdop"], gps["satellites"])
    data = nmea_epoch(float(drive.gps_t_s[0]), float(drive.lat_deg[0]), float(drive.lon_deg[0]),
                      0.0, 0.0, receiver=receiver)
    assert b"GST" not in data
    reader = NmeaReader()
    epoch = (reader.feed(data, 0.0) + reader.flush(float("inf")))[0]
    assert epoch.fix_quality == 1 and epoch.hdop == pytest.approx(gps["hdop"])


def test_synth_logs_phone_sessions_as_asked(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["synth", "--out", str(tmp_path), "--sessions", "1", "--minutes", "1",
                     "--profile", "phone", "--seed", "3", "--jitter-ms", "50",
                     "--quantum-deg", "1e-4", "--quiet"]) == 0
    [session] = [Path(line) for line in capsys.readouterr().out.split()]
    drive, _ = hdd.read_drive(session)
    assert drive.metadata["seed"] == 3000 and drive.metadata["position_quantum_deg"] == 1e-4
    expected = as_logged(synthesize_drive(3000, 1.0, "phone"), 0.05, 1e-4)
    assert np.allclose(drive.gps_t_s, expected.gps_t_s, atol=1e-6)
