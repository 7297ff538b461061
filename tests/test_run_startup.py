"""`gpsguard run` start-up: what it cannot open or use is one line with its sysexits code, and
what it starts with is logged."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import pytest

from gpsguard import cli
from gpsguard.errors import EX_UNAVAILABLE


@pytest.fixture(autouse=True)
def root_logging() -> Iterator[None]:
    """`run` points the root logger at this test's stderr; the next test gets it back as it was."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def write_config(folder: Path, can_section: str, extra: str = "") -> Path:
    path = folder / "gpsguard.toml"
    path.write_text(f'{can_section}\n[gps]\nport = "{folder / "no-gps"}"\n'
                    f'[log]\ndir = "log"\n[state]\ndir = "state"\n{extra}')
    return path


def run_lines(capsys: pytest.CaptureFixture[str], config: Path) -> tuple[int, list[str]]:
    code = cli.main(["run", "--config", str(config)])
    return code, capsys.readouterr().err.strip().splitlines()


def test_udp_multicast_without_msgpack_is_one_line_with_the_fix_exit_69(
        capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from can.interfaces.udp_multicast import bus, utils

    monkeypatch.setattr(utils, "msgpack", None)  # absent, whatever this machine has installed

    def no_multicast(*_args: object) -> None:
        raise AssertionError("the test must not open a multicast socket")

    monkeypatch.setattr(bus, "GeneralPurposeUdpMulticastBus", no_multicast)
    config = write_config(tmp_path, '[can]\ninterface = "udp_multicast"\nchannel = "239.74.163.2"')
    code, lines = run_lines(capsys, config)
    assert code == EX_UNAVAILABLE
    assert lines == ["gpsguard run: cannot open CAN udp_multicast/239.74.163.2: msgpack not installed "
                     "(python-can's udp_multicast interface needs msgpack: pip install msgpack)"]


def test_a_socketcan_interface_that_cannot_be_opened_is_one_line_with_a_hint_exit_69(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    # this host's kernel has no CAN (EAFNOSUPPORT); one with CAN has no such interface (ENODEV)
    config = write_config(tmp_path, '[can]\ninterface = "socketcan"\nchannel = "nocan7"')
    code, lines = run_lines(capsys, config)
    assert code == EX_UNAVAILABLE
    (line,) = lines
    assert line.startswith("gpsguard run: cannot open CAN socketcan/nocan7: ")
    assert "modprobe vcan && ip link add dev vcan0 type vcan" in line

