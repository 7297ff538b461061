"""The service unit's hardening, as ``systemd-analyze security`` scores it (offline: the unit
file itself, no running systemd needed). docs/reliability.md explains each open item."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parent.parent / "systemd" / "gpsguard.service"
OK_LEVEL = 2.5
EXPLAINED = {
    "RootDirectory=/RootImage=", "SupplementaryGroups=", "PrivateDevices=",
    "RestrictAddressFamilies=~AF_NETLINK", "RestrictAddressFamilies=~AF_UNIX",
    "RestrictAddressFamilies=~…", "ProcSubset=", "PrivateNetwork=", "PrivateUsers=",
    "DeviceAllow=", "UMask=",
}
"""The items still open, each explained in docs/reliability.md (## Security)."""


def analyze() -> str:
    tool = shutil.which("systemd-analyze")
    if tool is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI must have systemd-analyze (Debian package systemd)")
        pytest.skip("no systemd-analyze")
    done = subprocess.run([tool, "security", "--offline=true", "--no-pager", str(UNIT)],
                          capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, SYSTEMD_COLORS="0"))
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_the_unit_scores_ok_and_every_open_item_is_an_explained_one() -> None:
    report = analyze()
    level = re.search(r"Overall exposure level for gpsguard\.service: (\d+\.\d+) (\w+)", report)
    assert level is not None, report[-2000:]
    assert float(level.group(1)) <= OK_LEVEL and level.group(2) == "OK", level.group(0)
    open_items = {line.split()[1] for line in report.splitlines() if line.startswith("✗")}
    assert open_items == EXPLAINED, report
