"""The daemon's live pipeline on its own: receiver rates, GPS gaps, late CAN."""

from __future__ import annotations

from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from gpsguard.artifacts import bundled_artifacts, bundled_path, gpsguard_monitor, load_model
from gpsguard.core.geo import LocalFrame
from gpsguard.core.monitor import Verdict
from gpsguard.core.predictor import Predictor
from gpsguard.nmea import GpsEpoch, NmeaReader
from gpsguard.runtime.pipeline import LivePipeline
from gpsguard_tools.drive import Drive
from gpsguard_tools.jitter import jitter_fixes
from gpsguard_tools.prepare import (
    epoch_fixes,
    monitor_verdicts,
    predict_bodies,
    prepare_drive,
    run_monitor,
)
from gpsguard_tools.receiver_timing import live_judged, resampled
from gpsguard_tools.replay import gps_track, nmea_epoch, receiver_output
from gpsguard_tools.synth import synthesize_drive


def pipeline() -> LivePipeline:
    model = load_model(bundled_path("model.npz"))
    return LivePipeline(gpsguard_monitor(bundled_path("calibration.json"), model), model,
                        0.25, 0.25)


def epoch(utc_s: float, lat: float, lon: float, receive_s: float) -> GpsEpoch:
    return GpsEpoch(utc_time_s=utc_s % 86400.0, utc_date=datetime.fromtimestamp(utc_s, UTC).date(),
                    valid=True, lat_deg=lat, lon_deg=lon, speed_mps=None, course_deg=None,
                    satellites=12, hdop=0.8, fix_quality=1, sentence_types=("GGA", "RMC"),
                    receive_s=receive_s, raw_lines=())


def drive_straight(rate_hz: float, seconds: float = 60.0, speed_mps: float = 15.0,
                   latency_s: float = 0.05, step_m: float = 0.0, step_at_s: float = 1e9) -> list:
    """A car driving east at constant speed; CAN at 100 Hz, GPS at ``rate_hz``.

    The speedometer over-reads by 1.75 %, the middle of the range the bundled model was
    trained on (a perfect one would look 1.75 % slow to it: 0.26 m per 1 Hz epoch).
    """
    p = pipeline()
    frame = LocalFrame(37.4, -122.0)
    utc0 = 1_700_000_000.0
    verdicts = []
    period = 1.0 / rate_hz
    next_fix = period
    for i in range(int(seconds * 100)):
        t = i * 0.01
        p.on_speed(t, speed_mps * 1.0175)
        p.on_yaw_rate(t, 0.0)
        if t + 1e-9 >= next_fix + latency_s:
            east = speed_mps * next_fix + (step_m if next_fix >= step_at_s else 0.0)
            lat, lon = frame.to_lat_lon(east, 0.0)
            result = p.on_gps(epoch(utc0 + next_fix, float(lat), float(lon), t))
            if result is not None and result.verdict is not None:
                verdicts.append(result.verdict)
            next_fix += period
    return verdicts


@pytest.mark.parametrize("rate_hz", [1.0, 5.0, 10.0, 20.0])
def test_clean_driving_at_any_receiver_rate_gives_a_verdict_per_fix_and_no_alarm(
        rate_hz: float) -> None:
    verdicts = drive_straight(rate_hz)
    assert len(verdicts) >= 0.9 * 60 * min(rate_hz, 10.0)
    assert not any(v.anomalous for v in verdicts)
    # a 1 Hz fix is compared with the sum of its ten 0.1 s windows
    moving = [v for v in verdicts if v.heading_known]
    expected = 15.0 / min(rate_hz, 10.0)
    assert np.median([np.hypot(*v.predicted_en) for v in moving]) == pytest.approx(expected, rel=0.03)


def test_a_position_jump_at_1_hz_is_flagged() -> None:
    verdicts = drive_straight(1.0, step_m=3.0, step_at_s=40.0)
    flagged = [v for v in verdicts if v.anomalous]
    assert flagged and abs(flagged[0].t_s - 40.05) < 1.1


def test_an_epoch_is_counted_when_it_is_placed_and_a_dropped_one_is_never_judged() -> None:
    """The daemon places an epoch on arrival and judges it once its CAN frames are in; what
    placing says (its steps, dropped or not) is what judging does: STATUS counts a fix by it."""
    p = pipeline()
    for i in range(301):
        p.on_speed(i * 0.01, 0.0)
        p.on_yaw_rate(i * 0.01, 0.0)
    utc0 = 1_700_000_000.0
    offsets = (0.1, 0.2, 0.2, 0.1, 0.3, 0.35, 0.5, 2.9, -120.0, -119.9)
    placed = [p.place(epoch(utc0 + dt, 37.4, -122.0, 0.1 + k * 0.01))
              for k, dt in enumerate(offsets)]
    assert [(e.steps, e.restart) for e in placed] == [
        (0, False), (1, False), (None, False), (None, False), (1, False), (None, False),
        (2, False), (24, False), (1, True), (1, False)]
    assert (p.dropped_epochs, p.decimated_epochs, p.utc_jumps) == (2, 1, 1)
    results = [p.process(e) for e in placed]
    assert [r is None for r in results] == [e.dropped for e in placed]


def test_an_epoch_is_judged_at_once_when_the_newest_frames_are_within_the_hold() -> None:
    """The window's last grid sample is 5 ms before the fix; frames up to ``can_hold_s``
    older than that are enough, anything older makes the epoch wait for the next frame."""
    p = pipeline()
    p.can_hold_s = 0.02
    for i in range(101):
        p.on_speed(i * 0.01, 10.0)
        p.on_yaw_rate(i * 0.01, 0.0)
    newest = 1.0
    ready = {}
    for age_ms in (0, 10, 24, 26, 40):
        t_fix = newest + age_ms / 1e3
        placed = p.place(epoch(1_700_000_000.0 + t_fix, 37.4, -122.0, t_fix))
        ready[age_ms] = p.can_ready(placed)
        p.utc = type(p.utc)()  # every probe placed afresh, receive time = fix time
    assert ready == {0: True, 10: True, 24: True, 26: False, 40: False}
    p.can_hold_s = 0.0
    placed = p.place(epoch(1_700_000_000.0 + 1.004, 37.4, -122.0, 1.004))
    assert p.can_ready(placed)  # the last grid sample at 0.999 is covered by the frame at 1.0
    p.utc = type(p.utc)()
    placed = p.place(epoch(1_700_000_000.0 + 1.006, 37.4, -122.0, 1.006))
    assert not p.can_ready(placed)


def test_a_single_fix_is_placed_exactly_as_the_array_path_places_it() -> None:
    rng = np.random.default_rng(3)
    for lat0, lon0 in ((37.0, -122.0), (-33.9, 151.2), (64.1, -21.9), (0.0, 179.9)):
        frame = LocalFrame(lat0, lon0)
        lat = lat0 + rng.uniform(-0.4, 0.4, 200)
        lon = lon0 + rng.uniform(-0.4, 0.4, 200)
        east, north = frame.to_east_north(lat, lon)
        for i in range(lat.size):
            assert frame.point_to_east_north(float(lat[i]), float(lon[i])) == (east[i], north[i])


def test_a_jittered_1_hz_receiver_is_judged_on_the_epochs_evaluate_judges() -> None:
    """The daemon places each fix by the rule ``evaluate`` uses (core.placement): the same
    epochs judged, the CAN windows ending at the fix's epoch, not at its stamp."""
    drive = resampled(synthesize_drive(4, 3.0), 1.0, 0.05, np.random.default_rng(4))
    # (the daemon holds the CAN signals' last values a little past their end, evaluate not)
    drive = replace(drive, **{name: getattr(drive, name)[:-1]
                              for name in ("gps_t_s", "lat_deg", "lon_deg")})
    model = load_model(bundled_path("model.npz"))
    prepared = prepare_drive(drive)
    offline = run_monitor(gpsguard_monitor(bundled_path("calibration.json"), model), prepared,
                          predict_bodies(prepared, model),
                          epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m))
    offline_t = prepared.epoch_t_s[offline.decided] - drive.gps_t_s[0]
    assert offline_t.size >= 0.98 * drive.gps_t_s.size

    live, live_t = live_judged(drive, "hdd-like")
    assert live.judged_fixes == len(live_t) == offline_t.size
    np.testing.assert_allclose(live_t, offline_t, atol=1e-6)


def _replayed_verdicts(drive: Drive, calibration: Path, model: Predictor) -> list[Verdict]:
    """``drive`` fed to the daemon's pipeline as ``gpsguard replay`` feeds it: each fix as
    the NMEA the replayer writes (its UTC stamped to 10 ms), read by the daemon's NMEA reader
    on a clock that is the drive's own, once its CAN frames up to the hold are in."""
    pipeline = LivePipeline(gpsguard_monitor(calibration, model), model, 0.25, 0.25)
    reader = NmeaReader()
    track = gps_track(drive)
    receiver = receiver_output(drive)
    speed_t, yaw_t = drive.speed_t_s.tolist(), drive.yaw_t_s.tolist()
    speed = (drive.speed_kmh / 3.6).tolist()
    yaw = (-np.radians(drive.yaw_rate_dps_cw)).tolist()
    i = j = 0
    verdicts = []
    for k, t in enumerate(track.t_s.tolist()):
        while i < len(speed_t) and speed_t[i] <= t + 0.1:
            pipeline.on_speed(speed_t[i], speed[i])
            i += 1
        while j < len(yaw_t) and yaw_t[j] <= t + 0.1:
            pipeline.on_yaw_rate(yaw_t[j], yaw[j])
            j += 1
        data = nmea_epoch(t, float(track.lat_deg[k]), float(track.lon_deg[k]),
                          float(track.speed_mps[k]), float(track.course_deg[k]),
                          receiver=receiver)
        for gps in reader.feed(data, t) + reader.flush(t + 1e-3):
            result = pipeline.on_gps(gps)
            if result is not None and result.verdict is not None:
                verdicts.append(result.verdict)
    return verdicts


def test_a_replayed_jittered_phone_drive_gets_evaluates_verdicts() -> None:
    """The NMEA stamps a logger's receive times to 10 ms; the daemon places what it reads,
    evaluate the recorded times. Placed on the same stamps, each fix goes to the same epoch,
    so the daemon judges evaluate's fixes with the same CAN windows: the same verdicts."""
    drive = jitter_fixes(synthesize_drive(61, 4.0, "phone"), np.random.default_rng(61),
                         0.02, 0.05)
    model_path, calibration = bundled_artifacts("phone")
    model = load_model(model_path)
    prepared = prepare_drive(drive)
    offline = [v for _, _, v in monitor_verdicts(
        gpsguard_monitor(calibration, model), prepared, predict_bodies(prepared, model),
        epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m))]
    live = _replayed_verdicts(drive, calibration, model)
    # the daemon holds the CAN signals' last values a little past their end, evaluate not
    live = live[:len(offline)]
    assert len(live) == len(offline) >= 0.95 * drive.gps_t_s.size
    # the same epoch for every fix (the daemon clock is the drive's, mapped by its delays)
    np.testing.assert_allclose([v.t_s for v in live], [v.t_s for v in offline], rtol=0.0,
                               atol=0.02)
    assert [v.attack for v in live] == [v.attack for v in offline]
    assert [v.alarm for v in live] == [v.alarm for v in offline]
    np.testing.assert_allclose([v.displacement_error_m for v in live],
                               [v.displacement_error_m for v in offline], atol=0.1)
    np.testing.assert_allclose([v.consistency_score for v in live],
                               [v.consistency_score for v in offline], atol=0.05)
