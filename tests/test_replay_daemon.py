"""A drive replayed into the daemon with its fixes at their recorded times (a 1 Hz logger's)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gpsguard_tools.demo import run_scenario
from gpsguard_tools.jitter import jittered_1hz
from gpsguard_tools.synth import synthesize_drive

SPEED = 10.0


def test_the_daemon_reads_every_fix_of_a_jittered_1hz_drive(tmp_path: Path) -> None:
    drive = jittered_1hz(synthesize_drive(8, 2.0, "consumer"), np.random.default_rng(8))
    result = run_scenario(tmp_path, SPEED, drive, [], announce=False, gps_rate_hz=None)
    fixes = drive.gps_t_s.size
    assert result.facts["gps_fixes"]["written"] == fixes
    assert result.facts["epochs"] == fixes
    assert result.facts["nmea_epochs"] == fixes
    assert not any(result.facts["nmea_bad"].values())
