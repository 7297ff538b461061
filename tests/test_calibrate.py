"""Calibration: the leave-one-session-out margin, short drives and other input rates."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gpsguard.cli import main
from gpsguard_tools import hdd
from gpsguard_tools.calibrate import MIN_MARGIN, loso_margin
from gpsguard_tools.receiver_timing import resampled
from gpsguard_tools.synth import synthesize_drive


def test_the_margin_covers_the_worst_held_out_session() -> None:
    # session 2's largest error is 1.5x the others': the margin must be at least that, +10 %
    assert loso_margin([1.0, 1.0, 1.5]) == pytest.approx(1.65)
    assert loso_margin([1.0, 1.01, 0.99]) == MIN_MARGIN
    assert loso_margin([2.0]) == MIN_MARGIN


def write_resampled(tmp: Path, seed: int, speed_every: int, gps_every: int) -> Path:
    """A 3-minute drive with speed at 100/speed_every Hz and GPS at 100/gps_every Hz."""
    d = synthesize_drive(seed, 3.0)
    d = replace(d, speed_t_s=d.speed_t_s[::speed_every], speed_kmh=d.speed_kmh[::speed_every],
                gps_t_s=d.gps_t_s[::gps_every], lat_deg=d.lat_deg[::gps_every],
                lon_deg=d.lon_deg[::gps_every])
    out = tmp / f"s{seed}"
    hdd.write_drive(d, out)
    return out


@pytest.mark.parametrize(("speed_every", "gps_every", "epochs_per_min"),
                         [(1, 1, 600), (2, 100, 60)], ids=["100Hz", "50Hz-speed-1Hz-gps"])
def test_calibration_works_on_short_drives_at_other_rates(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                          speed_every: int, gps_every: int,
                                                          epochs_per_min: int) -> None:
    for seed in (41, 42):
        write_resampled(tmp_path / "drives", seed, speed_every, gps_every)
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(tmp_path / "drives"), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    section = json.loads(out.read_text())["predictors"]["mlp"]
    # two 3-minute drives: about 6 minutes of compared epochs, and the command says how many
    assert 0.8 * 6 * epochs_per_min <= section["epochs_used"] <= 6 * epochs_per_min
    assert f"{section['epochs_used']} epochs from 2 sessions" in printed
    for key in ("displacement_threshold_m", "speed_threshold_mps", "mu0_m", "sigma0_m"):
        assert np.isfinite(section[key]) and section[key] > 0
    assert section["n0"] == section["epochs_used"]


def test_calibration_on_a_loggers_jittered_1_hz_fixes_says_how_many_it_compared(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Fix times that are a logger's receive times (±50 ms) land on no 0.1 s epoch; each is
    placed on its nearest one (core.placement), so calibration compares nearly every fix
    (it used to end in "calibration needs at least two compared epochs")."""
    for seed in (41, 42):
        drive = resampled(synthesize_drive(seed, 3.0), 1.0, 0.05, np.random.default_rng(seed))
        hdd.write_drive(drive, tmp_path / "drives" / f"s{seed}")
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(tmp_path / "drives"), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    for seed in (41, 42):
        line = next(x for x in printed.splitlines() if x.startswith(f"s{seed}: "))
        read, compared = int(line.split()[1]), int(line.split()[-2])
        assert line == (f"s{seed}: {read} fixes read, {read} placed on epochs (dropped: none),"
                        f" {compared} compared")
        assert compared >= read - 3  # the anchor, the first fix judged against it, the end
    assert json.loads(out.read_text())["predictors"]["mlp"]["epochs_used"] >= 2 * (180 - 3)


def test_calibrate_prints_and_records_the_false_alarm_rate_it_predicts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    hdd.write_drive(synthesize_drive(43, 3.0, "consumer"), tmp_path / "drives" / "s43")
    thresholds = {}
    for target in (1.0, 0.1):
        out = tmp_path / f"cal-{target}.json"
        assert main(["calibrate", str(tmp_path / "drives"), "--out", str(out), "--quiet",
                     "--target-per-hour", str(target)]) == 0
        printed = capsys.readouterr().out
        document = json.loads(out.read_text())
        assert document["metadata"]["target_per_hour"] == target
        predictions = document["metadata"]["false_alarms"]["mlp"]
        section = document["predictors"]["mlp"]
        assert "false_alarms" not in section  # the detector's section holds only its own
        for key in ("displacement_threshold_m", "speed_threshold_mps"):
            p = predictions[key]
            assert p["threshold"] == section[key]
            # four static thresholds and three tests per horizon, any of which alarms:
            # a tenth of the target each
            assert p["share_per_hour"] == target / 10
            assert 0 < p["predicted_per_hour"] <= target / 10
            assert p["minutes_driven"] == pytest.approx(3.0, abs=0.1)
            assert p["minutes_needed"] >= p["minutes_driven"] * 0.999
            assert f"    {key} {section[key]:.3f}: predicts " in printed
        for horizon in section["consistency"]["horizons"]:
            key = f"consistency_{horizon['horizon_s']:g}s_z_threshold"
            p = predictions[key]
            assert p["threshold"] == horizon["z_threshold"]
            assert p["share_per_hour"] == target / 10
            assert 0 < p["predicted_per_hour"] <= target / 10
            assert p["minutes_needed"] >= p["minutes_driven"] * 0.999
            assert f"    {key} {horizon['z_threshold']:.3f}: predicts " in printed
        assert "false_alarms" not in section["consistency"]
        thresholds[target] = section["displacement_threshold_m"]
    # a rarer false alarm is bought with a higher threshold
    assert thresholds[0.1] > thresholds[1.0]


def test_a_target_rate_that_is_not_positive_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["calibrate", str(tmp_path), "--out", str(tmp_path / "c.json"),
              "--target-per-hour", "0"])
    assert exit_.value.code == 2
    assert "must be a positive number, got '0'" in capsys.readouterr().err
