"""``gpsguard faults``: what an engineer reads back from a fault log. ``list`` and ``show``
as text and as JSON, ``plot`` as a figure (its axes and traces, not its pixels), and bad
input (damaged lines and values, an open event, a missing freeze frame) said, never a
traceback; and evaluate's ROC plot, the other figure an engineer reads."""

from __future__ import annotations

import argparse
import calendar
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from gpsguard.artifacts import bundled_path
from gpsguard.commands import faults
from gpsguard.config import load_config, load_dbc
from gpsguard.core.alarm import AlarmState
from gpsguard.core.detector import AttackType
from gpsguard.core.geo import LocalFrame
from gpsguard.core.monitor import Verdict
from gpsguard.faultlog import (
    Event,
    FaultLog,
    FreezeFrame,
    can_mapping,
    group_events,
    log_files,
    new_event_id,
    read_log,
)
from gpsguard.faultlog.plot import event_figure
from gpsguard.faultlog.summary import event_series, summarize
from gpsguard.faultlog.track import Track, dead_reckon, event_track, parse_fixes
from gpsguard.runtime import events
from gpsguard.runtime.assemble import detector_parts
from gpsguard.runtime.recorder import FaultRecorder


def track_of(event: Event, folder: Path) -> Track:
    return event_track(event, folder, None)


# --- gpsguard faults -----------------------------------------------------------------------

ORIGIN = (48.137, 11.575)
SPEED_MPS, YAW_DPS, COURSE0_DEG = 10.0, 5.0, 30.0
TOD0 = 8 * 3600.0  # 08:00:00 UTC at t = 1000 s on the daemon's clock


def truth_en(t: float) -> tuple[float, float]:
    """A constant left turn from the origin: east/north (m) after t seconds."""
    r = math.radians(YAW_DPS)
    psi0 = math.radians(90 - COURSE0_DEG)
    psi = psi0 + r * t
    return (SPEED_MPS / r * (math.sin(psi) - math.sin(psi0)),
            -SPEED_MPS / r * (math.cos(psi) - math.cos(psi0)))


def rmc(tod: float, lat: float, lon: float, course: float) -> str:
    h, rem = divmod(tod, 3600)
    m, s = divmod(rem, 60)
    body = (f"GPRMC,{int(h):02d}{int(m):02d}{s:05.2f},A,"
            f"{int(lat):02d}{(lat % 1) * 60:08.5f},N,{int(lon):03d}{(lon % 1) * 60:08.5f},E,"
            f"{SPEED_MPS / 0.514444:.2f},{course % 360:.2f},131226,,,A")
    checksum = 0
    for ch in body:
        checksum ^= ord(ch)
    return f"${body}*{checksum:02X}\r\n"


def write_event_log(folder: Path) -> str:
    """A 20 s drive, an onset at t = 1010 s with samples and a clear, a second open event."""
    config = load_config(_config_file(folder))
    db = load_dbc(config)
    frame_lookup = LocalFrame(*ORIGIN)
    log = FaultLog(folder, 1_000_000, 2)
    ff = FreezeFrame(folder, freeze_frame_s=5.0)
    event_id = new_event_id(calendar.timegm((2026, 12, 13, 8, 0, 10)))
    onset_fix = {}
    for k in range(2001):  # CAN at 100 Hz
        t = 1000 + k / 100
        speed = db.get_message_by_name(config.can.speed.message)
        yaw = db.get_message_by_name(config.can.yaw_rate.message)
        ff.add_can(can.Message(arbitration_id=speed.frame_id, is_extended_id=False, channel="can0",
                               data=speed.encode({"SPEED": SPEED_MPS * 3.6})), t)
        ff.add_can(can.Message(arbitration_id=yaw.frame_id, is_extended_id=False, channel="can0",
                               data=yaw.encode({"YAW_RATE": YAW_DPS})), t)
        if k % 10 == 0:  # GPS at 10 Hz
            east, north = truth_en(k / 100)
            lat, lon = frame_lookup.to_lat_lon(east, north)
            course = COURSE0_DEG - YAW_DPS * k / 100
            ff.add_nmea(rmc(TOD0 + k / 100, float(lat), float(lon), course), t)
            if k == 1000:
                onset_fix = {"utc_time_s": TOD0 + 10.0, "lat_deg": float(lat), "lon_deg": float(lon),
                             "speed_mps": SPEED_MPS, "valid": True}
                paths = ff.trigger(event_id, t)
                log.write({"kind": "onset", "event_id": event_id, "monotonic_s": t,
                           "time_utc": "2026-12-13T08:00:10.000Z", "attack_type": "turn_by_turn",
                           "score": 3.5, "displacement_error_m": 0.8, "speed_error_mps": 0.1,
                           "epsilon_m": 0.12, "thresholds": {"displacement_m": 0.23, "speed_mps": 2.6},
                           "gps_fix": onset_fix, "can": can_mapping(config.can),
                           "alarm_state": "raised", "freeze_frame": paths})
            if 1000 < k <= 1250:
                log.write({"kind": "sample", "event_id": event_id, "monotonic_s": t,
                           "displacement_error_m": 0.8 + k / 1000, "threshold_m": 0.23,
                           "epsilon_m": 0.12, "adaptive_mu_m": 0.05,
                           "score": 4.0 + (k - 1000) / 100, "anomalous": k < 1200,
                           "latched": k >= 1100, "consistency_score": (k - 1000) / 100,
                           "consistency_residual_m": (k - 1000) / 50})
        ff.poll(t)
    log.write({"kind": "clear", "event_id": event_id, "monotonic_s": 1012.5, "duration_s": 2.5,
               "time_utc": "2026-12-13T08:00:12.500Z", "attack_type": "turn_by_turn",
               "max_score": 6.5, "cleared_because": "GPS agreed again for 3 epochs",
               "alarm_state": "calm"})
    log.write({"kind": "onset", "event_id": "20261213T090000Z-0000", "monotonic_s": 4600.0,
               "time_utc": "2026-12-13T09:00:00.000Z", "attack_type": "small_bias", "score": 1.2})
    return event_id


def _config_file(folder: Path) -> Path:
    path = folder / "gpsguard.toml"
    path.write_text('[can]\ninterface = "virtual"\nchannel = "can0"\n')
    return path


def run_faults(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="gpsguard faults")
    faults.add_arguments(parser)
    return faults.run(parser.parse_args(argv))


def test_faults_list(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    event_id = write_event_log(tmp_path)
    assert run_faults(["list", "--dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["EVENT", "ID", "TIME", "(UTC)", "TYPE", "MAX", "SCORE", "DURATION"]
    assert out[1].split() == [event_id, "2026-12-13T08:00:10.000Z", "turn_by_turn", "6.50", "2.5", "s"]
    assert out[2].split() == ["20261213T090000Z-0000", "2026-12-13T09:00:00.000Z", "small_bias",
                              "1.20", "open"]


def test_faults_list_after_a_power_cut_skips_the_torn_last_line_and_says_so(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    event_id = write_event_log(tmp_path)
    whole = read_log(tmp_path).records
    with open(tmp_path / "faults.jsonl", "ab") as fh:  # a write the power cut tore
        fh.write(b'{"event_id": "20261213T090001Z-0000", "kind": "sam')
    assert run_faults(["list", "--dir", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert captured.err.strip() == f"gpsguard faults: skipped 1 unreadable line(s) in {tmp_path}"
    assert event_id in captured.out and "small_bias" in captured.out
    assert read_log(tmp_path).records == whole  # every complete record before it


def test_faults_list_on_a_missing_folder_is_an_error(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert run_faults(["list", "--dir", str(tmp_path / "absent")]) == 1
    assert "no such folder" in capsys.readouterr().err
    assert run_faults(["list", "--dir", str(tmp_path)]) == 0
    assert capsys.readouterr().out.startswith("no fault events in")


def test_faults_show_unknown_event(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_event_log(tmp_path)
    assert run_faults(["show", "1999", "--dir", str(tmp_path)]) == 1
    assert "no event '1999'" in capsys.readouterr().err
    assert run_faults(["show", "2026", "--dir", str(tmp_path)]) == 1
    assert "ambiguous" in capsys.readouterr().err


def test_dead_reckoning_of_the_freeze_frame_follows_the_gps_track(tmp_path: Path) -> None:
    event_id = write_event_log(tmp_path)
    event = group_events(read_log(tmp_path).records)[event_id]
    track = track_of(event, tmp_path)
    gps_e, gps_n = track.gps_en
    assert track.dr_en is not None and track.onset_en is not None
    dr_e, dr_n = track.dr_en
    assert len(gps_e) == 101  # 5 s either side at 10 Hz
    assert track.onset_index == 50  # the dead reckoning starts at the onset's fix
    assert (dr_e[0], dr_n[0]) == (gps_e[50], gps_n[50])
    assert math.hypot(dr_e[-1] - gps_e[-1], dr_n[-1] - gps_n[-1]) < 0.5
    assert math.hypot(gps_e[-1] - gps_e[50], gps_n[-1] - gps_n[50]) > 45  # ~50 m driven since
    onset_e, onset_n = track.onset_en
    assert math.hypot(onset_e - gps_e[50], onset_n - gps_n[50]) < 0.05


def test_dead_reckon_straight_and_full_circle() -> None:
    t = np.arange(0, 10.001, 0.01)
    east, north = dead_reckon(t, np.full(t.size, 5.0), np.zeros(t.size), math.pi / 2)
    assert east[-1] == pytest.approx(0.0, abs=1e-9) and north[-1] == pytest.approx(50.0)
    rate = 2 * math.pi / 10.0
    east, north = dead_reckon(t, np.full(t.size, 5.0), np.full(t.size, rate), 0.0)
    assert math.hypot(east[-1], north[-1]) < 0.2  # back at the start after one circle
    assert north.max() == pytest.approx(2 * 5.0 / rate, rel=0.01)  # turned left (north of east)


def test_faults_plot_writes_a_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    event_id = write_event_log(tmp_path)
    out = tmp_path / "plot.png"
    assert run_faults(["plot", event_id, "--dir", str(tmp_path), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    assert capsys.readouterr().out.strip() == str(out)


def test_faults_plot_without_samples_or_dbc(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    event_id = write_event_log(tmp_path)
    records = [r for r in read_log(tmp_path).records if r["kind"] != "sample"]
    for record in records:
        if record["kind"] == "onset" and "can" in record:
            record["can"]["dbc"] = {"path": str(tmp_path / "moved.dbc"), "sha256": "0"}
    for p in log_files(tmp_path):
        p.unlink()
    log = FaultLog(tmp_path, 1_000_000, 2)
    for record in records:
        log.write(record)
    out = tmp_path / "plot.png"
    assert run_faults(["plot", event_id, "--dir", str(tmp_path), "--out", str(out)]) == 1
    assert "pass --dbc" in capsys.readouterr().err
    assert run_faults(["plot", event_id, "--dir", str(tmp_path), "--out", str(out),
                       "--dbc", str(bundled_path("gpsguard.dbc"))]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_runtime_modules_do_not_import_matplotlib() -> None:
    code = ("import sys, gpsguard.config, gpsguard.faultlog, gpsguard.commands.faults; "
            "sys.exit('matplotlib' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_parse_fixes_takes_valid_rmc_and_gga_once_per_epoch() -> None:
    good = rmc(TOD0, 48.5, 11.25, 90.0)
    gga_same = "$GPGGA,080000.00,4830.00000,N,01115.00000,E,1,08,0.9,500.0,M,47.0,M,,*"
    gga_next = "$GPGGA,080001.00,4830.00600,N,01115.00000,E,1,08,0.9,500.0,M,47.0,M,,*"
    no_fix = rmc(TOD0 + 2, 1.0, 1.0, 0.0).replace(",A,", ",V,", 1)
    lines = [good, _checksummed(gga_same), _checksummed(gga_next), no_fix,
             good.replace("4830", "4831"),  # checksum no longer matches
             "$GPRMC,garbage", "not nmea at all", _checksummed(gga_next.replace(",1,08", ",0,08"))]
    fixes = parse_fixes(lines)
    assert list(fixes.tod_s) == [TOD0, TOD0 + 1]
    assert list(fixes.lat_deg) == pytest.approx([48.5, 48.5001])
    assert list(fixes.lon_deg) == pytest.approx([11.25, 11.25])
    assert fixes.course_deg[0] == 90.0 and math.isnan(fixes.course_deg[1])  # GGA has no course


def _checksummed(sentence: str) -> str:
    body = sentence[1:-1]
    checksum = 0
    for ch in body:
        checksum ^= ord(ch)
    return f"${body}*{checksum:02X}"


# --- show, list: text and JSON --------------------------------------------------------------


def test_faults_show_prints_a_summary_not_the_records(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    event_id = write_event_log(tmp_path)
    assert run_faults(["show", event_id[:18], "--dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    fields = {line[:27].strip(): line[27:] for line in lines[1:] if line.startswith("  ")}
    onset = read_log(tmp_path).records[0]
    assert lines[0] == f"event {event_id}: turn_by_turn"
    assert fields["onset (UTC)"] == "2026-12-13T08:00:10.000Z"
    assert fields["clear (UTC)"] == "2026-12-13T08:00:12.500Z"
    assert fields["duration"] == "2.5 s"
    assert fields["position at onset"] == (f"{onset['gps_fix']['lat_deg']:.6f}, "
                                           f"{onset['gps_fix']['lon_deg']:.6f}")
    assert fields["max per-epoch score"] == "6.50 (threshold 1)"
    assert fields["peak displacement error"] == ("2.05 m at +2.5 s; static threshold 0.23 m "
                                                 "(8.9×), adaptive bound μ + ε 0.17 m (ε 0.12 m)")
    assert fields["peak consistency score"] == "2.50 at +2.5 s (threshold 1)"
    assert fields["cleared because"] == "GPS agreed again for 3 epochs"
    assert fields["alarm state"] == "raised at onset, calm at clear"
    assert fields["sample records"] == "25"
    size = (tmp_path / "freeze" / f"{event_id}.log").stat().st_size
    assert f"    freeze/{event_id}.log  {size} bytes" in lines
    assert any(line.startswith(f"    freeze/{event_id}.nmea  ") for line in lines)
    assert len(lines) < 20 and '"attack_type"' not in out  # a summary, not the raw records


def test_faults_show_an_open_event_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_event_log(tmp_path)
    assert run_faults(["show", "20261213T09", "--dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "event 20261213T090000Z-0000: small_bias, OPEN"
    fields = {line[:27].strip(): line[27:] for line in out[1:] if line.startswith("  ")}
    assert fields["clear (UTC)"] == "- (still open, or the clear was lost)"
    assert fields["duration"] == "open (0.0 s of records so far)"
    assert fields["cleared because"] == "-" and fields["position at onset"] == "-"
    assert fields["alarm state"] == "- (not recorded)"


def test_faults_show_json_prints_the_summary_and_the_records(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    event_id = write_event_log(tmp_path)
    assert run_faults(["show", event_id, "--dir", str(tmp_path), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    summary = shown["summary"]
    assert summary["event_id"] == event_id and summary["attack_type"] == "turn_by_turn"
    assert (summary["onset_utc"], summary["clear_utc"]) == ("2026-12-13T08:00:10.000Z",
                                                            "2026-12-13T08:00:12.500Z")
    assert summary["duration_s"] == 2.5 and summary["open"] is False
    peak = summary["peaks"]["displacement_error_m"]
    assert peak["value"] == pytest.approx(2.05) and peak["at_s"] == pytest.approx(2.5)
    assert peak["threshold_m"] == 0.23 and peak["mu_plus_epsilon_m"] == pytest.approx(0.17)
    assert summary["peaks"]["consistency_score"]["threshold"] == 1.0
    assert [f["path"] for f in summary["freeze_frame"]] == [f"freeze/{event_id}.log",
                                                            f"freeze/{event_id}.nmea"]
    assert shown["onset"]["kind"] == "onset" and shown["clear"]["kind"] == "clear"
    assert len(shown["samples"]) == 25


def test_faults_list_json_prints_the_list(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    event_id = write_event_log(tmp_path)
    assert run_faults(["list", "--dir", str(tmp_path), "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert listed == [
        {"event_id": event_id, "onset_utc": "2026-12-13T08:00:10.000Z", "attack_type": "turn_by_turn",
         "max_score": 6.5, "duration_s": 2.5, "open": False, "unverified": False},
        {"event_id": "20261213T090000Z-0000", "onset_utc": "2026-12-13T09:00:00.000Z",
         "attack_type": "small_bias", "max_score": 1.2, "duration_s": None, "open": True,
         "unverified": False}]


def test_an_alarm_that_went_unverified_is_named_so_in_list_and_show(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    event_id = "20261213T100000Z-0000"
    log = FaultLog(tmp_path, 1_000_000, 2)
    log.write({"kind": "onset", "event_id": event_id, "monotonic_s": 100.0,
               "time_utc": "2026-12-13T10:00:00.000Z", "attack_type": "turn_by_turn",
               "score": 0.2, "latched": True, "alarm_state": "raised"})
    reason = ("unverified: the dead-reckoned track, 13 s old, can no longer tell the gps from "
              "its own drift (off by 248.52 m within its bound 273.20 m for 3.0 s)")
    log.write({"kind": "clear", "event_id": event_id, "monotonic_s": 113.0, "duration_s": 13.0,
               "time_utc": "2026-12-13T10:00:13.000Z", "attack_type": "turn_by_turn",
               "max_score": 0.4, "cleared_because": reason, "alarm_state": "unverified"})

    assert run_faults(["list", "--dir", str(tmp_path)]) == 0
    assert "13.0 s, then unverified" in capsys.readouterr().out
    assert run_faults(["list", "--dir", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["unverified"] is True
    assert run_faults(["show", event_id, "--dir", str(tmp_path)]) == 0
    fields = {line[:27].strip(): line[27:] for line in capsys.readouterr().out.splitlines()
              if line.startswith("  ")}
    assert fields["alarm state"].startswith("raised at onset, unverified at clear (ended "
                                            "without the GPS coming back")
    assert fields["cleared because"] == reason


def test_json_out_writes_the_file_and_prints_nothing(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    event_id = write_event_log(tmp_path)
    out = tmp_path / "events.json"
    assert run_faults(["list", "--dir", str(tmp_path), "--json-out", str(out)]) == 0
    assert capsys.readouterr().out == ""
    assert [e["event_id"] for e in json.loads(out.read_text())] == [event_id, "20261213T090000Z-0000"]


def test_list_json_is_an_option_of_the_gpsguard_command(tmp_path: Path) -> None:
    write_event_log(tmp_path)
    done = subprocess.run([sys.executable, "-m", "gpsguard", "faults", "list", "--json",
                           "--dir", str(tmp_path)], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert len(json.loads(done.stdout)) == 2


# --- plot: the figure's axes and traces ------------------------------------------------------


def _legend(ax: Any) -> list[str]:
    legend = ax.get_legend()
    return [] if legend is None else [t.get_text() for t in legend.get_texts()]


def test_the_plot_shows_errors_on_a_log_axis_against_both_thresholds_and_the_alarm(
        tmp_path: Path) -> None:
    event_id = write_event_log(tmp_path)
    event = group_events(read_log(tmp_path).records)[event_id]
    fig = event_figure(event, tmp_path)
    axes = {ax.get_label(): ax for ax in fig.axes}
    assert set(axes) == {"track", "error", "scores", "alarm"}
    assert _legend(axes["track"]) == ["GPS before the onset", "GPS from the onset",
                                      "dead reckoning from the onset (CAN)",
                                      "end of the dead reckoning", "onset fix"]
    error = axes["error"]
    assert error.get_yscale() == "log"
    assert _legend(error) == ["displacement error |d_gps − d_pred|", "static threshold",
                              "adaptive bound μ + ε"]
    by_label = {line.get_label(): line for line in error.get_lines()}
    assert np.nanmax(by_label["displacement error |d_gps − d_pred|"].get_ydata()) == pytest.approx(2.05)
    assert np.nanmax(by_label["adaptive bound μ + ε"].get_ydata()) == pytest.approx(0.17)
    scores = axes["scores"]
    assert scores.get_yscale() == "log"
    assert _legend(scores) == ["per-epoch score (max over the checks)", "consistency score (horizons)",
                               "threshold (1)"]
    one = {line.get_label(): line for line in scores.get_lines()}["threshold (1)"]
    assert list(one.get_ydata()) == [1, 1]
    # onset and clear marked on both time panels
    for ax in (error, scores):
        marks = sorted(line.get_xdata()[0] for line in ax.get_lines()
                       if len(set(line.get_xdata())) == 1 and line.get_label().startswith("_"))
        assert marks == [0.0, pytest.approx(2.5)]
    assert [t.get_text() for t in axes["alarm"].get_yticklabels()] == [
        "latched (horizons)", "per-epoch checks", "alarm raised"]
    assert len(axes["alarm"].collections) == 3  # one band each
    title = fig.get_suptitle()
    assert title.startswith(f"turn_by_turn · 2026-12-13T08:00:10.000Z · cleared after 2.5 s · "
                            f"event {event_id}")
    assert "cleared: GPS agreed again for 3 epochs" in title


def test_the_alarm_bands_follow_the_sample_records(tmp_path: Path) -> None:
    event_id = write_event_log(tmp_path)
    series = event_series(group_events(read_log(tmp_path).records)[event_id])
    sampled = [(t, a, latched) for t, a, latched in zip(series.t_s, series.anomalous, series.latched,
                                                        strict=True) if not math.isnan(a)]
    assert [a for t, a, _ in sampled if t < 1.95] == [1.0] * 19  # per-epoch alarm until +2.0 s
    assert [latched for t, _, latched in sampled if t >= 0.95] == [1.0] * 16  # latched from +1.0 s


# --- bad input: said, never a traceback ----------------------------------------------------


def test_a_missing_freeze_frame_is_said_in_show_and_leaves_the_plot_without_its_track(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    event_id = write_event_log(tmp_path)
    (tmp_path / "freeze" / f"{event_id}.nmea").unlink()
    assert run_faults(["show", event_id, "--dir", str(tmp_path)]) == 0
    assert f"    freeze/{event_id}.nmea  missing" in capsys.readouterr().out.splitlines()
    event = group_events(read_log(tmp_path).records)[event_id]
    track = {ax.get_label(): ax for ax in event_figure(event, tmp_path).axes}["track"]
    assert any("no freeze-frame NMEA file" in " ".join(t.get_text().split()) for t in track.texts)
    out = tmp_path / "plot.png"
    assert run_faults(["plot", event_id, "--dir", str(tmp_path), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_an_open_event_without_freeze_frame_or_samples_still_plots(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_event_log(tmp_path)
    out = tmp_path / "open.png"
    assert run_faults(["plot", "20261213T09", "--dir", str(tmp_path), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    event = group_events(read_log(tmp_path).records)["20261213T090000Z-0000"]
    fig = event_figure(event, tmp_path)
    assert "small_bias · 2026-12-13T09:00:00.000Z · open" in fig.get_suptitle()
    error = {ax.get_label(): ax for ax in fig.axes}["error"]
    assert "no sample records" in error.get_title()
    assert "static threshold (not recorded)" in _legend(error)


def test_a_damaged_line_is_counted_and_the_rest_shown(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    event_id = write_event_log(tmp_path)
    text = (tmp_path / "faults.jsonl").read_text().splitlines(keepends=True)
    text[5] = text[5][: len(text[5]) // 2] + "\n"  # a sample cut in half
    text.insert(3, "\x00\x00garbage\n")
    (tmp_path / "faults.jsonl").write_text("".join(text))
    assert run_faults(["show", event_id, "--dir", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert captured.err.strip() == f"gpsguard faults: skipped 2 unreadable line(s) in {tmp_path}"
    assert "  sample records           24" in captured.out.splitlines()


def test_damaged_values_are_shown_as_missing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = FaultLog(tmp_path, 1_000_000, 2)
    log.write({"kind": "onset", "event_id": "E1", "monotonic_s": "soon", "time_utc": 5,
               "attack_type": ["x"], "score": "high", "gps_fix": "here", "thresholds": [],
               "freeze_frame": {"can": 3, "nmea": "freeze/E1.nmea"}, "latched": "yes"})
    log.write({"kind": "sample", "event_id": "E1", "monotonic_s": 1.0, "displacement_error_m": "big",
               "threshold_m": None, "anomalous": 1, "consistency_score": True})
    log.write({"kind": "clear", "event_id": "E1", "monotonic_s": None, "duration_s": "long",
               "cleared_because": 7})
    assert run_faults(["show", "E1", "--dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("event E1: type not recorded\n")
    assert "  peaks                    - (no errors recorded)" in out
    assert run_faults(["plot", "E1", "--dir", str(tmp_path), "--out", str(tmp_path / "e1.png")]) == 0


json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats()
                           | st.text(max_size=8), lambda inner: st.lists(inner, max_size=3)
                           | st.dictionaries(st.text(max_size=8), inner, max_size=3), max_leaves=6)
field_names = st.sampled_from(["monotonic_s", "time_utc", "attack_type", "score", "max_score",
                               "displacement_error_m", "threshold_m", "epsilon_m", "adaptive_mu_m",
                               "adaptive", "thresholds", "consistency", "consistency_score",
                               "anomalous", "latched", "gps_fix", "freeze_frame", "duration_s",
                               "cleared_because"])
records = st.lists(st.fixed_dictionaries(
    {"event_id": st.just("E"), "kind": st.sampled_from(["onset", "sample", "clear"])},
    optional={"fields": st.dictionaries(field_names, json_values, max_size=6)}), max_size=6)


@settings(max_examples=300, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(records)
@example([{"event_id": "E", "kind": "onset", "fields": {"score": math.nan, "monotonic_s": math.inf}},
          {"event_id": "E", "kind": "clear", "fields": {"max_score": math.inf}}])
def test_any_json_values_in_the_records_give_a_summary_never_an_exception(
        tmp_path: Path, drawn: list[dict[str, Any]]) -> None:
    # json.loads reads NaN and Infinity too, so a damaged log can hold them
    flat = [{"event_id": r["event_id"], "kind": r["kind"], **r.get("fields", {})} for r in drawn]
    for event in group_events(flat).values():
        summary = summarize(event, tmp_path)
        json.dumps(summary, allow_nan=False)  # strict JSON: no NaN leaks into --json
        faults.format_summary(summary)
        faults.format_table([event], tmp_path)


# --- what the daemon writes for the plot -------------------------------------------------------


def test_sample_records_carry_the_scores_and_the_alarm_state(tmp_path: Path) -> None:
    (tmp_path / "gpsguard.toml").write_text('[can]\ninterface = "virtual"\nchannel = "views"\n'
                                            f'[log]\ndir = "{tmp_path / "log"}"\n')
    config = load_config(tmp_path / "gpsguard.toml")
    model, monitor, calibration = detector_parts(config)
    recorder = FaultRecorder(config, model.identity, calibration, monitor, lambda: 1_765_670_400.0)
    verdict = Verdict(t_s=10.0, attack=AttackType.NONE, score=0.4, displacement_error_m=0.05,
                      speed_error_mps=0.1, epsilon_m=0.12, deviation_m=0.01, static=False,
                      gps_speed_mps=10.0, sensor_speed_mps=10.0, gps_en=(1.0, 0.0),
                      predicted_en=(1.0, 0.0), heading_known=True, latched=AttackType.SMALL_BIAS,
                      consistency_score=1.7, consistency_residual_m=4.2,
                      alarm_state=AlarmState.CLEARING)
    recorder.sample(events.Event("E", AttackType.SMALL_BIAS, 9.0, 3.0), verdict)
    sample = read_log(tmp_path / "log").records[0]
    assert sample["anomalous"] is False and sample["latched"] is True
    assert sample["alarm_state"] == "clearing"
    assert (sample["consistency_score"], sample["consistency_residual_m"]) == (1.7, 4.2)
    assert sample["adaptive_mu_m"] == monitor.detector.dbscan.mu


# --- evaluate's ROC plot ------------------------------------------------------------------


def test_the_roc_plot_is_a_grid_of_titled_panels_with_one_legend_for_every_row() -> None:
    from gpsguard_tools.plots import roc_figure, roc_points

    rng = np.random.default_rng(0)
    attacks = ["turn-by-turn", "stop", "overshoot", "small-bias", "small-bias-scaled", "slow-drift",
               "stealthy-drift"]
    rows = ["paper", "static-only", "gpsguard", "gpsguard-epoch", "chi2-gate", "dead-reckoning"]
    curves = {row: {a: roc_points(rng.random(200) < 0.5, rng.normal(size=200)) for a in attacks}
              for row in rows}
    fig = roc_figure(curves, "ROC per attack — test")
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(fig.axes) == 9 and len(visible) == 7  # 3 × 3, two panels left empty
    assert [ax.get_title() for ax in visible] == sorted(attacks)
    assert all(ax.get_xscale() == "symlog" for ax in visible)
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["chance", *rows]
    styles = {(line.get_color(), line.get_linestyle()) for line in visible[0].get_lines()[1:]}
    assert len(styles) == len(rows)  # coinciding rows stay apart
    labelled = [ax for ax in visible if ax.get_xlabel()]
    assert [ax.get_title() for ax in labelled] == ["stealthy-drift", "stop", "turn-by-turn"]
    assert fig.get_suptitle() == "ROC per attack — test"
