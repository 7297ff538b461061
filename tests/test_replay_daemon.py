"""A drive replayed into the daemon with its fixes at their recorded times (a 1 Hz logger's)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from gpsguard.artifacts import bundled_path, gpsguard_monitor, load_model
from gpsguard_tools.demo import run_scenario
from gpsguard_tools.jitter import jittered_1hz
from gpsguard_tools.prepare import epoch_fixes, predict_bodies, prepare_drive, run_monitor
from gpsguard_tools.synth import synthesize_drive

SPEED = 10.0


def test_the_daemon_reads_every_fix_of_a_jittered_1hz_drive_and_judges_those_evaluate_judges(
        tmp_path: Path) -> None:
    drive = jittered_1hz(synthesize_drive(8, 2.0, "consumer"), np.random.default_rng(8))
    # (the daemon holds the CAN signals' last values a little past their end, evaluate not)
    drive = replace(drive, **{name: getattr(drive, name)[:-1]
                              for name in ("gps_t_s", "lat_deg", "lon_deg")})
    result = run_scenario(tmp_path, SPEED, drive, [], announce=False, gps_rate_hz=None)
    fixes = drive.gps_t_s.size
    assert result.facts["gps_fixes"]["written"] == fixes
    assert result.facts["epochs"] == fixes
    assert result.facts["nmea_epochs"] == fixes
    assert not any(result.facts["nmea_bad"].values())
    # each NMEA epoch's UTC is its fix's recorded time (to 10 ms): the daemon places it on
    # the epoch evaluate places the recorded fix on, and judges the same fixes
    # a 1 Hz receiver: auto judges it with the phone profile
    model = load_model(bundled_path("model-phone.npz"))
    prepared = prepare_drive(drive)
    offline = run_monitor(gpsguard_monitor(bundled_path("calibration-phone.json"), model),
                          prepared, predict_bodies(prepared, model),
                          epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m))
    judged = int(offline.decided.sum())
    assert judged >= 0.98 * fixes
    # (detector.profile = "auto" judges nothing until it has chosen: the epochs it waited)
    waited = result.facts["auto_profile"]["waiting_epochs"]
    assert result.facts["auto_profile"]["chosen"]["profile"] == "phone" and waited < 10
    assert result.facts["judged_fixes"] == judged - waited
