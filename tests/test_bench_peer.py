"""gpsguard bench: the daemon's CPU beside can.logger's on the same frames (what is run and
reported; no figure is asserted)."""

from __future__ import annotations

import pytest

from gpsguard_tools import bench_daemon
from gpsguard_tools.bench_steady import CAN_LOGGER, candump_spec, logger_filters


def test_the_peers_get_the_daemons_filters() -> None:
    filters = [{"can_id": 0x5B0, "can_mask": 0x7FF, "extended": False},
               {"can_id": 0x18FEF100, "can_mask": 0x1FFFFFFF, "extended": True}]
    assert logger_filters(filters) == ["5B0:7FF", "18FEF100:1FFFFFFF"]
    assert candump_spec("vcan0", filters) == "vcan0,5B0:7FF,18FEF100:1FFFFFFF"


@pytest.mark.slow
def test_can_logger_is_measured_beside_the_daemon_on_the_same_frames() -> None:
    steady = bench_daemon.steady_state(2.0)
    assert steady["can_bus"] == "python-can virtual"
    logger = steady["peers"][CAN_LOGGER]
    assert logger["how"] == "this process's main thread"
    assert logger["cpu_percent"] > 0 and logger["daemon_cpu_ratio"] > 0
    # it received every frame the daemon's filters pass: here every frame replayed
    assert logger["frames_logged"] == steady["can_frames"] > 0
    assert len(steady["daemon_thread_cpu_percent"]) == 3


@pytest.mark.slow
def test_the_daemon_can_be_measured_alone() -> None:
    steady = bench_daemon.steady_state(1.0, peers=False)
    assert steady["peers"] == {} and steady["daemon_cpu_percent"] > 0
