"""`gpsguard run` start-up: what it cannot open or use is one line with its sysexits code, and
what it starts with is logged."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from gpsguard import __version__, cli
from gpsguard.artifacts import bundled_path, load_model
from gpsguard.config import load_config
from gpsguard.errors import EX_CANTCREAT, EX_CONFIG, EX_UNAVAILABLE

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "daemon"), str(ROOT / "tools")]))


@pytest.fixture(autouse=True)
def root_logging() -> Iterator[None]:
    """`run` points the root logger at this test's stderr; the next test gets it back as it was."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


def write_config(folder: Path, can_section: str, extra: str = "", log: str = "") -> Path:
    path = folder / "gpsguard.toml"
    path.write_text(f'{can_section}\n[gps]\nport = "{folder / "no-gps"}"\n'
                    f'[log]\ndir = "log"\n{log}[state]\ndir = "state"\n{extra}')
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



# --- the bundle: config, DBC, model and calibrations, loaded once and checked before the daemon ---


VIRTUAL_CAN = '[can]\ninterface = "virtual"\nchannel = "startup-test"'


def calibration_without(tmp_path: Path, drop: str | None = None, identity: str | None = None) -> Path:
    document = json.loads(bundled_path("calibration.json").read_text())
    section = document["predictors"]["mlp"]
    if drop is not None:
        del section[drop]
    if identity is not None:
        section["predictor_identity"] = identity
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(document))
    return path


@pytest.mark.parametrize(("kind", "extra", "key", "says"), [
    ("calibration without its consistency section",
     '[detector]\ncalibration = "calibration.json"\n', "detector.calibration",
     "predictors.mlp.consistency: missing"),
    ("model and calibration that do not belong together",
     '[detector]\ncalibration = "calibration.json"\n', "detector.calibration",
     "predictor_identity' is mlp-0000000000000000, but the model is mlp-"),
    ("DBC without the configured signal", '[can.speed]\nsignal = "NO_SUCH_SIGNAL"\n',
     "can.speed.signal", "has no signal 'NO_SUCH_SIGNAL'"),
    ("a model file that is no model", '[detector]\nmodel = "/etc/passwd"\n', "detector.model",
     "/etc/passwd: cannot read model file: not a gpsguard model (.npz"),
], ids=["no-consistency", "mismatch", "dbc-signal", "not-npz"])
def test_an_artifact_problem_is_one_line_naming_file_and_key_exit_78(
        capsys: pytest.CaptureFixture[str], tmp_path: Path, kind: str, extra: str, key: str,
        says: str) -> None:
    if kind.startswith("calibration without"):
        calibration_without(tmp_path, drop="consistency")
    elif kind.startswith("model and calibration"):
        calibration_without(tmp_path, identity="mlp-0000000000000000")
    config = write_config(tmp_path, VIRTUAL_CAN, extra)
    code, lines = run_lines(capsys, config)
    assert code == EX_CONFIG, kind
    (line,) = lines
    assert line.startswith(f"gpsguard run: {config}: {key}: "), line
    assert says in line and "allow_pickle" not in line, line


def test_config_dbc_model_and_calibration_are_each_read_once_from_config_to_daemon(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import cantools
    import numpy as np

    from gpsguard.runtime.assemble import build_daemon
    from gpsguard.runtime.clock import SystemClock

    files = {calibration_without(tmp_path): "calibration", tmp_path / "input.dbc": "dbc",
             tmp_path / "model.npz": "model"}
    (tmp_path / "input.dbc").write_bytes(bundled_path("gpsguard.dbc").read_bytes())
    (tmp_path / "model.npz").write_bytes(bundled_path("model.npz").read_bytes())
    reads: list[str] = []

    def counting(real: Any) -> Any:
        def call(path: Any, *args: Any, **kwargs: Any) -> Any:
            if isinstance(path, str | Path) and Path(path) in files:
                reads.append(files[Path(path)])
            return real(path, *args, **kwargs)
        return call

    monkeypatch.setattr(cantools.database, "load_file", counting(cantools.database.load_file))
    monkeypatch.setattr(np, "load", counting(np.load))
    monkeypatch.setattr(Path, "read_text", counting(Path.read_text))
    config = load_config(write_config(tmp_path, VIRTUAL_CAN + '\ndbc = "input.dbc"',
                                      '[detector]\ncalibration = "calibration.json"\n'
                                      'model = "model.npz"\n'))
    with can.Bus(interface="virtual", channel="startup-test") as bus:
        build_daemon(config, bus, SystemClock())
    assert sorted(reads) == ["calibration", "dbc", "model"]


# --- log and state folders, log level ---------------------------------------------------------------


def test_a_log_dir_that_cannot_be_written_is_refused_at_start_exit_73(tmp_path: Path) -> None:
    (tmp_path / "log").write_text("a file where the folder should be")
    config = write_config(tmp_path, VIRTUAL_CAN)
    done = subprocess.run([sys.executable, "-m", "gpsguard", "run", "--config", str(config)],
                          capture_output=True, text=True, timeout=60, env=ENV)
    assert done.returncode == EX_CANTCREAT, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"gpsguard run: {config}: log.dir: cannot write in {tmp_path / 'log'}: Not a directory"]


def test_log_level_is_case_insensitive(tmp_path: Path) -> None:
    config = load_config(write_config(tmp_path, VIRTUAL_CAN, log='level = "WARNING"\n'))
    assert config.log.level == "warning"


# --- what the daemon starts with ---------------------------------------------------------------------


def test_start_up_logs_version_can_gps_model_and_calibration_before_running(tmp_path: Path) -> None:
    config = write_config(tmp_path, VIRTUAL_CAN)
    proc = subprocess.Popen([sys.executable, "-m", "gpsguard", "run", "--config", str(config)],
                            stderr=subprocess.PIPE, text=True, env=ENV)
    assert proc.stderr is not None
    lines: list[str] = []
    try:
        for line in proc.stderr:  # ends at "gpsguard running", or when the process does
            lines.append(line.strip())
            if line.strip().endswith("gpsguard running"):
                break
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
    finally:
        proc.kill()
        proc.stderr.close()
    model = load_model(bundled_path("model.npz")).identity
    starting = [line for line in lines if f"gpsguard {__version__} starting:" in line]
    assert len(starting) == 1, lines
    for part in ("CAN virtual/startup-test", f"GPS {tmp_path / 'no-gps'}", "mode gpsguard",
                 f"model {model}", "calibration sha256 "):
        assert part in starting[0], starting[0]
