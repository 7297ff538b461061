"""gpsguard replay from the command line: sessions with attacks and labels, recorded logs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from gpsguard.cli import main
from gpsguard.errors import EX_DATAERR, EX_NOINPUT, EX_UNAVAILABLE
from gpsguard_tools import hdd
from gpsguard_tools.jitter import jittered_1hz
from gpsguard_tools.replay_cli import ReplayArgumentError, parse_attack, plan_attacks
from gpsguard_tools.synth import synthesize_drive

FIXTURE = Path(__file__).parent / "data" / "comma2k19-rav4"


def test_attack_arguments_parse_and_fail_loudly() -> None:
    assert parse_attack("turn-by-turn:onset=30,magnitude=45") == (
        "turn-by-turn", {"onset": 30.0, "magnitude": 45.0})
    assert parse_attack("stop") == ("stop", {})
    with pytest.raises(ReplayArgumentError, match="unknown type 'turn'"):
        parse_attack("turn")
    with pytest.raises(ReplayArgumentError, match="unknown parameter 'at'"):
        parse_attack("stop:at=3")
    with pytest.raises(ReplayArgumentError, match="onset must be a number"):
        parse_attack("stop:onset=soon")


def test_drift_attacks_are_planned_with_a_fixed_rate_or_the_bundled_epsilon() -> None:
    from gpsguard.artifacts import bundled_path, load_calibration, load_model

    drive = synthesize_drive(5, 7.0)  # room for the longest drift (60 + 300 + 5 s)
    slow, stealthy, given = plan_attacks(
        drive, [parse_attack("slow-drift"), parse_attack("stealthy-drift:onset=70"),
                parse_attack("slow-drift:magnitude=0.3,duration=40")], seed=1, drift_mps=0.5)
    assert slow.kind == "slow-drift" and slow.drift_mps == 0.5
    cal = load_calibration(bundled_path("calibration.json"), load_model(bundled_path("model.npz")))
    assert stealthy.magnitude == pytest.approx(0.9 * cal.epsilon_sigmas * cal.sigma0_m)
    assert stealthy.onset_s - float(drive.gps_t_s[0]) == pytest.approx(70.0, abs=0.2)
    assert given.drift_mps == 0.3 and given.hold_s == 40.0
    with pytest.raises(ReplayArgumentError, match="magnitude must be positive"):
        plan_attacks(drive, [parse_attack("slow-drift:magnitude=-1")], seed=1)


def test_a_session_replays_with_an_attack_and_writes_its_labels(tmp_path: Path) -> None:
    sessions = tmp_path / "s"
    assert main(["synth", "--out", str(sessions), "--sessions", "1", "--minutes", "2",
                 "--seed", "3", "--quiet"]) == 0
    session = next(sessions.iterdir())
    labels = tmp_path / "labels.json"
    done = subprocess.run(
        [sys.executable, "-m", "gpsguard", "replay", str(session), "--can-interface", "virtual",
         "--can-channel", "replay-test", "--gps-pty", "--speed", "40", "--gps-rate", "10", "--attack",
         "small-bias:onset=70", "--labels-out", str(labels), "--quiet"],
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().startswith("/dev/pts/")  # the pty's path, for the daemon
    doc = json.loads(labels.read_text())
    (attack,) = doc["attacks"]
    assert attack["kind"] == "small-bias" and attack["onset_rel_s"] == pytest.approx(70.0, abs=0.2)
    attacked = [e for e in doc["epochs"] if e["attacked"]]
    assert len(attacked) == 101
    assert attacked[0]["t_rel_s"] == pytest.approx(70.1, abs=0.15)
    assert doc["epochs"][-1]["offset"]  # the offset is held after the ramp


def replay_nmea(argv: list[str]) -> bytes:
    """Run ``gpsguard replay`` in this process, its NMEA to a pipe; what it wrote."""
    read_fd, write_fd = os.pipe()
    chunks: list[bytes] = []
    reader = threading.Thread(target=lambda: chunks.extend(iter(lambda: os.read(read_fd, 65536), b"")))
    reader.start()
    try:
        assert main(["replay", *argv, "--can-interface", "virtual", "--can-channel", "nmea-test",
                     "--gps-fd", str(write_fd), "--speed", "200"]) == 0  # closes write_fd
    finally:
        reader.join(timeout=60)
        os.close(read_fd)
    return b"".join(chunks)


def test_a_jittered_1hz_session_replays_every_fix_at_its_time(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    drive = jittered_1hz(synthesize_drive(4, 2.0, "consumer"), np.random.default_rng(1))
    hdd.write_drive(drive, tmp_path / "one-hz")
    nmea = replay_nmea([str(tmp_path / "one-hz")])
    gga = [line for line in nmea.split(b"\r\n") if line.startswith(b"$GPGGA")]
    assert len(gga) == drive.gps_t_s.size
    first = datetime.fromtimestamp(round(float(drive.gps_t_s[0]), 2), tz=UTC)
    assert gga[0].split(b",")[1] == f"{first:%H%M%S}.{first.microsecond // 10_000:02d}".encode()
    assert (f"GPS: {drive.gps_t_s.size} fixes recorded, {drive.gps_t_s.size} written at their "
            "recorded times") in capsys.readouterr().err


def test_a_regular_10hz_session_replays_the_same_bytes_by_default_and_at_10hz(
        tmp_path: Path) -> None:
    hdd.write_drive(synthesize_drive(4, 2.0, "consumer"), tmp_path / "ten-hz")
    default = replay_nmea([str(tmp_path / "ten-hz")])
    at_10 = replay_nmea([str(tmp_path / "ten-hz"), "--gps-rate", "10"])
    assert default == at_10 and default.count(b"$GPRMC") > 1000


def test_repeated_rows_of_a_session_are_said_even_when_quiet(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    drive = synthesize_drive(4, 1.0, "consumer")
    csv = hdd.write_drive(drive, tmp_path / "twice")
    for name, line in (("rtk_pos.csv", 5), ("rtk_pos.csv", 9), ("vel.csv", 3)):
        lines = (csv / name).read_text().splitlines(keepends=True)
        (csv / name).write_text("".join(lines[:line] + [lines[line]] + lines[line:]))
    nmea = replay_nmea([str(tmp_path / "twice"), "--quiet"])
    assert nmea.count(b"$GPGGA") == drive.gps_t_s.size
    err = capsys.readouterr().err
    assert (f"GPS: {drive.gps_t_s.size + 2} fixes recorded, {drive.gps_t_s.size} written at their "
            "recorded times; 2 repeat an earlier fix's time") in err
    assert "vel.csv: 1 exact duplicate rows, not sent twice" in err


def test_a_recorded_log_is_not_resampled(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "gpsguard", "replay", str(FIXTURE / "rav4.log"), "--nmea",
         str(FIXTURE / "rav4.nmea"), "--can-interface", "virtual", "--gps-pty", "--gps-rate", "1"],
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "gpsguard replay: --gps-rate resamples an HDD session's fixes; a recorded log's NMEA is "
        "replayed as recorded"]


def test_a_recorded_log_with_its_nmea_replays(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "gpsguard", "replay", str(FIXTURE / "rav4.log"), "--nmea",
         str(FIXTURE / "rav4.nmea"), "--can-interface", "virtual", "--can-channel", "log-test",
         "--gps-pty", "--speed", "30"],
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "7461 frames, 579 GPS epochs sent" in done.stderr
    assert "GPS: 579 fixes recorded, 579 written at their recorded times" in done.stderr


def test_a_missing_session_is_a_clear_error(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "gpsguard", "replay", str(tmp_path / "nope"),
                           "--gps-pty", "--can-interface", "virtual"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == EX_NOINPUT
    assert done.stderr.strip().splitlines() == [f"gpsguard replay: cannot read {tmp_path / 'nope'}: "
                                                "no such file or folder"]


def test_a_can_bus_that_cannot_be_opened_is_one_line_with_a_hint_exit_69(tmp_path: Path) -> None:
    # this host's kernel has no CAN (EAFNOSUPPORT); one with CAN has no such interface (ENODEV)
    done = subprocess.run([sys.executable, "-m", "gpsguard", "replay", str(FIXTURE / "rav4.log"),
                           "--nmea", str(FIXTURE / "rav4.nmea"), "--gps-pty",
                           "--can-interface", "socketcan", "--can-channel", "nocan7"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == EX_UNAVAILABLE, done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith("gpsguard replay: cannot open CAN socketcan/nocan7: ")
    assert "modprobe vcan && ip link add dev vcan0 type vcan" in line


@pytest.mark.parametrize("content", [b"garbage line\n", b"garbage\x00\xff\n"], ids=["text", "binary"])
def test_a_can_log_that_cannot_be_parsed_is_one_line_exit_65(tmp_path: Path, content: bytes) -> None:
    log = tmp_path / "bad.log"
    log.write_bytes(content)
    done = subprocess.run([sys.executable, "-m", "gpsguard", "replay", str(log), "--nmea",
                           str(FIXTURE / "rav4.nmea"), "--gps-pty", "--can-interface", "virtual"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == EX_DATAERR, done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(f"gpsguard replay: {log}: not a CAN log python-can can read (")
