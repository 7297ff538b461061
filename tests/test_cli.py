"""The CLI's shared conventions: --version, numbers checked by argparse, quiet SIGPIPE, and
gps-check reading every source the daemon reads, reporting gaps in full and failing on bad data."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from functools import reduce
from operator import xor
from pathlib import Path

import pytest

from gpsguard import __version__, cli
from gpsguard.artifacts import bundled_artifacts, load_model
from gpsguard.errors import EX_CANTCREAT, EX_DATAERR, EX_NOINPUT, EX_UNAVAILABLE

ROOT = Path(__file__).resolve().parent.parent
NMEA = ROOT / "tests" / "data" / "nmea"
EX_ARGPARSE = 2


def _sentence(body: str) -> str:
    return f"${body}*{reduce(xor, body.encode('ascii'), 0):02X}\r\n"


def _epoch(second: int) -> str:
    hhmmss = f"12{second // 60:02d}{second % 60:02d}.00"
    return (_sentence(f"GPGGA,{hhmmss},4807.0380,N,01131.0000,E,1,08,0.9,545.4,M,,,,")
            + _sentence(f"GPRMC,{hhmmss},A,4807.0380,N,01131.0000,E,0.0,0.0,211226,,"))


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# --- --version ------------------------------------------------------------------------------------


def test_version_names_the_package_and_each_bundled_model_and_calibration(
        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        cli.main(["--version"])
    out = capsys.readouterr().out
    assert done.value.code == 0
    assert out.startswith(f"gpsguard {__version__}\n")
    for profile in ("hdd-like", "consumer", "phone"):
        model, _ = bundled_artifacts(profile)
        assert f"{profile}: model {load_model(model).identity}" in out


# --- numbers --------------------------------------------------------------------------------------


@pytest.mark.parametrize("argv", [
    ["demo", "--speed", "0"], ["demo", "--speed", "nan"], ["synth", "--out", "x", "--minutes", "0"],
    ["synth", "--out", "x", "--sessions", "-1"], ["replay", "s", "--gps-pty", "--speed", "0"],
    ["replay", "s", "--gps-pty", "--max-late-ms", "-1"], ["evaluate", "s", "--report-dir", "r",
                                                          "--repeats", "0"],
    ["gps-check", "f", "--seconds", "0"], ["gps-check", "f", "--max-bad-rate", "1.5"],
    ["train", "s", "--out", "m.npz", "--epochs", "0"], ["ramp-bound", "s", "--seed", "-3"],
])
def test_a_number_out_of_range_is_an_argparse_error(capsys: pytest.CaptureFixture[str],
                                                     argv: list[str]) -> None:
    with pytest.raises(SystemExit) as done:
        cli.main(argv)
    err = capsys.readouterr().err
    assert done.value.code == EX_ARGPARSE
    assert "error: argument" in err and "Traceback" not in err


# --- SIGPIPE --------------------------------------------------------------------------------------


def test_output_cut_short_by_a_closed_pipe_ends_quietly(tmp_path: Path) -> None:
    capture = tmp_path / "long.nmea"
    capture.write_text("".join(_epoch(s) for s in range(3000)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "daemon"), str(ROOT / "tools")]))
    proc = subprocess.Popen([sys.executable, "-m", "gpsguard", "gps-check", str(capture), "--list"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    assert proc.stdout is not None and proc.stderr is not None
    first = proc.stdout.readline()  # `| head -1`: one line read, then the pipe is closed
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.wait(timeout=60)
    assert first.startswith(b"12:00:00.000")
    assert err == ""
    assert proc.returncode == cli.EX_SIGPIPE


# --- gps-check ------------------------------------------------------------------------------------


def test_missing_fields_are_listed_as_a_dash_not_none(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(capsys, "gps-check", str(NMEA / "sirf_1hz.nmea"), "--list")
    assert code == 0
    assert "None" not in out
    no_fix = next(line for line in out.splitlines() if "no fix" in line)
    assert " - " in no_fix


def test_every_gap_is_counted_the_text_says_how_many_are_not_shown_and_json_has_them_all(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    seconds = [s for s in range(200) if s % 8 != 3]  # one epoch in eight lost: 25 gaps
    capture = tmp_path / "damaged.nmea"
    capture.write_text("".join(_epoch(s) for s in seconds))
    code, out, _ = _run(capsys, "gps-check", str(capture))
    assert code == 0
    assert "gaps: 25" in out
    assert "… and 5 more" in out
    code, out, _ = _run(capsys, "gps-check", str(capture), "--json")
    report = json.loads(out)
    assert report["gaps"] == 25
    assert report["gap_list"][0] == {"from": "12:00:02.000", "to": "12:00:04.000", "seconds": 2.0}
    assert len(report["gap_list"]) == 25


def test_max_bad_rate_fails_a_capture_with_more_bad_sentences_than_allowed(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    good = "".join(_epoch(s) for s in range(10))  # 20 good sentences
    bad = "$GPGGA,120010.00,4807.0380,N,01131.0000,E,1,08,0.9,545.4,M,,,,*00\r\n" * 5
    capture = tmp_path / "noisy.nmea"
    capture.write_text(good + bad)  # 5 bad of 25: 20 %
    assert _run(capsys, "gps-check", str(capture), "--max-bad-rate", "0.25")[0] == 0
    code, _, err = _run(capsys, "gps-check", str(capture), "--max-bad-rate", "0.1")
    assert code == EX_DATAERR
    assert err.strip().splitlines() == [f"gpsguard gps-check: 20.00 % of the sentences in {capture} "
                                        "are bad, more than --max-bad-rate 0.1"]


class _FakeGpsd:
    """A loopback TCP server speaking enough gpsd: VERSION, then after ?WATCH the NMEA lines."""

    def __init__(self, nmea: bytes) -> None:
        self.nmea = nmea
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.watch = b""
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        conn, _ = self.server.accept()
        with conn:
            conn.sendall(b'{"class":"VERSION","release":"3.25","proto_major":3}\n')
            while not self.watch.endswith(b";\n"):
                self.watch += conn.recv(1024)
            conn.sendall(b'{"class":"DEVICES","devices":[]}\n' + self.nmea)
            self.done.wait(30.0)

    def close(self) -> None:
        self.done.set()
        self.thread.join(5.0)
        self.server.close()


@pytest.fixture
def fake_gpsd() -> Iterator[_FakeGpsd]:
    gpsd = _FakeGpsd((NMEA / "sirf_1hz.nmea").read_bytes().replace(b"\r", b"\r\n"))
    yield gpsd
    gpsd.close()


def test_gps_check_reads_gpsd_as_gps_source_names_it(capsys: pytest.CaptureFixture[str],
                                                     fake_gpsd: _FakeGpsd) -> None:
    code, out, _ = _run(capsys, "gps-check", f"gpsd://127.0.0.1:{fake_gpsd.port}", "--seconds", "1",
                        "--json")
    assert code == 0
    assert b'"nmea":true' in fake_gpsd.watch
    report = json.loads(out)
    assert report["epochs"] == 12 and report["valid_fixes"] == 10


def test_gps_check_on_gpsd_not_listening_is_one_line_exit_69(capsys: pytest.CaptureFixture[str]
                                                              ) -> None:
    with socket.create_server(("127.0.0.1", 0)) as closed:
        port = closed.getsockname()[1]
    code, out, err = _run(capsys, "gps-check", f"gpsd://127.0.0.1:{port}", "--seconds", "0.1")
    assert code == EX_UNAVAILABLE
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"gpsd://127.0.0.1:{port}" in lines[0] and "gpsd" in lines[0]


# --- one --json convention ------------------------------------------------------------------------


JSON_COMMANDS = {  # command -> arguments it needs besides the JSON options
    "bench": [], "ramp-bound": ["s"], "score": ["c.log", "--labels", "l.json"], "gps-check": ["f"],
}
JSON_OUT_COMMANDS = {"bench": [], "ramp-bound": ["s"], "demo": []}


@pytest.mark.parametrize("name", sorted(JSON_COMMANDS))
def test_json_is_a_flag_that_prints_to_stdout(name: str) -> None:
    args = cli.build_parser(name).parse_args([name, *JSON_COMMANDS[name], "--json"])
    assert args.json is True


@pytest.mark.parametrize("name", sorted(JSON_OUT_COMMANDS))
def test_json_out_names_the_file_to_write(name: str, tmp_path: Path) -> None:
    out = tmp_path / "out.json"
    args = cli.build_parser(name).parse_args([name, *JSON_OUT_COMMANDS[name], "--json-out", str(out)])
    assert args.json_out == out


def test_a_json_file_that_cannot_be_written_is_one_line_exit_73(tmp_path: Path) -> None:
    from gpsguard.commands.output import write_json
    from gpsguard.errors import CannotCreateError

    target = tmp_path / "no-such-folder" / "out.json"
    with pytest.raises(CannotCreateError) as info:
        write_json(target, {"a": 1})
    assert info.value.exit_code == EX_CANTCREAT
    assert str(info.value) == f"cannot write {target}: No such file or directory"


# --- offline commands: what they cannot open ------------------------------------------------------


def test_score_names_a_missing_capture_exit_66(capsys: pytest.CaptureFixture[str],
                                               tmp_path: Path) -> None:
    missing = tmp_path / "capture.log"
    code, _, err = _run(capsys, "score", str(missing), "--labels", str(tmp_path / "l.json"))
    assert code == EX_NOINPUT
    assert err.strip().splitlines() == [f"gpsguard score: cannot read {missing}: no such file"]


def test_synth_names_a_folder_it_cannot_create_exit_73(capsys: pytest.CaptureFixture[str],
                                                       tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    out = tmp_path / "file" / "sessions"
    code, _, err = _run(capsys, "synth", "--out", str(out), "--sessions", "1", "--minutes", "0.1",
                        "--quiet")
    assert code == EX_CANTCREAT
    assert err.strip().splitlines() == [f"gpsguard synth: cannot create {out}: Not a directory"]
