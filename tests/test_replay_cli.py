"""gpsguard replay from the command line: sessions with attacks and labels, recorded logs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gpsguard.cli import main
from gpsguard.errors import EX_DATAERR, EX_NOINPUT, EX_UNAVAILABLE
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
         "--can-channel", "replay-test", "--gps-pty", "--speed", "40", "--attack",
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


def test_a_recorded_log_with_its_nmea_replays(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "gpsguard", "replay", str(FIXTURE / "rav4.log"), "--nmea",
         str(FIXTURE / "rav4.nmea"), "--can-interface", "virtual", "--can-channel", "log-test",
         "--gps-pty", "--speed", "30"],
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "7461 frames, 579 GPS epochs sent" in done.stderr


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
