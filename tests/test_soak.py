"""A shortened soak (``python -m gpsguard_tools.soak``; the full one is an hour, figures in
docs/reliability.md): the bounded properties that are not timings."""

from __future__ import annotations

from pathlib import Path

import pytest

from gpsguard_tools.soak import soak

MINUTES = 5.0
WARMUP_MIN = 1.5
SPEED = 5.0
CAN_RATE_HZ = 200.0
FREEZE_WINDOW_S = 10.0 + 2.0 + 18.0
"""The demo config's freeze_frame_s, the recorder's lag and room for a busy machine's late
poll: the buffer is a time window, it must not grow with the length of the run."""


@pytest.mark.slow
def test_a_soak_loses_nothing_and_its_memory_and_queues_stay_flat(tmp_path: Path) -> None:
    figures = soak(MINUTES, SPEED, seed=61, out=tmp_path, warmup_min=WARMUP_MIN)
    assert figures["can_frames_sent"] == MINUTES * 60.0 * CAN_RATE_HZ
    assert figures["can_frames_lost"] == 0 and figures["queue_dropped"] == 0, figures
    assert figures["epochs_processed"] == figures["gps_epochs_sent"], figures
    assert figures["bad_can"] == {} and figures["bad_nmea"] == 0, figures
    assert figures["frame_crc_failures"] == 0 and figures["frame_counter_lost"] == 0, figures
    assert figures["waiting_max"] <= 3, figures  # epochs waiting for their CAN data
    assert figures["freeze_frames_max"] <= CAN_RATE_HZ * FREEZE_WINDOW_S, figures
    assert figures["rss_growth_mb"] <= 2.0, figures["rss_mb_every_5_min"]
    assert figures["false_alarms"] == 0
    assert figures["threads_alive_after"] == [], figures  # the daemon's threads all ended
