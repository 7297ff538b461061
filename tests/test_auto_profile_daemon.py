"""The daemon with ``detector.profile = "auto"`` (the demo's config names no profile): it
judges nothing until the receiver has shown its profile, then judges with that one, end to
end over python-can's virtual bus."""

from __future__ import annotations

import logging
import re
from collections.abc import Callable
from pathlib import Path

import pytest

from gpsguard.frames import DaemonState
from gpsguard_tools.demo import run_scenario
from gpsguard_tools.nmea_writer import with_checksum
from gpsguard_tools.synth import synthesize_drive

SPEED = 5.0
SEED = 4111


def as_rtk_receiver(_t_rel_s: float, data: bytes) -> bytes:
    """The epoch's GGA with fix quality 4 (RTK fixed), as an RTK receiver writes it."""
    lines = []
    for line in data.decode("ascii").splitlines():
        fields = line[1:line.index("*")].split(",")
        if fields[0].endswith("GGA"):
            fields[6] = "4"
            line = with_checksum(",".join(fields)).strip()
        lines.append(line + "\r\n")
    return "".join(lines).encode("ascii")


Filter = Callable[[float, bytes], bytes] | None


@pytest.mark.parametrize(("profile", "nmea_filter", "rule"), [
    ("consumer", None, "noise"),
    ("hdd-like", None, "noise"),
    ("hdd-like", as_rtk_receiver, "rtk-quality"),
])
def test_auto_judges_a_drive_with_the_profile_its_receiver_shows(
        tmp_path: Path, caplog: pytest.LogCaptureFixture, profile: str, nmea_filter: Filter,
        rule: str) -> None:
    caplog.set_level(logging.INFO, logger="gpsguard")
    drive = synthesize_drive(SEED, 0.5, profile)
    result = run_scenario(tmp_path, SPEED, drive, [], nmea_filter, announce=False)
    chosen = [r.getMessage() for r in caplog.records if "receiver profile " in r.getMessage()]
    assert len(chosen) == 1, chosen
    assert f"receiver profile {profile} (auto) chosen from " in chosen[0], chosen[0]
    assert f" by {rule}: " in chosen[0]
    waited = re.search(r"; (\d+) epochs before it were not judged", chosen[0])
    assert waited is not None and (int(waited[1]) > 0) == (rule == "noise"), chosen[0]
    states = [int(s["STATE"]) for _, s in result.capture.status]
    # starting while the profile is chosen (fixes come, none is judged), then ok for good
    first_ok = states.index(DaemonState.OK)
    assert set(states[:first_ok]) == {DaemonState.STARTING}
    assert set(states[first_ok:]) == {DaemonState.OK}, states
    assert result.false_alarms == 0
