"""``detector.profile = "auto"``: the profile the receiver's own NMEA points to
(``gpsguard.receiver_profile``), on synthetic drives of each profile written as NMEA and on
the real receivers of the gpsd corpus."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from gpsguard import cli
from gpsguard.receiver_profile import (
    DECIDE_WITHIN_S,
    NOISE_DIFFERENCES,
    ProfileChooser,
    choose_profile,
)
from gpsguard_tools.auto_profile_bench import drive_nmea, epochs_of, receiver_nmea
from gpsguard_tools.nmea_writer import format_gga, format_gst, format_rmc
from gpsguard_tools.synth import as_logged, synthesize_drive

GPSD = Path(__file__).parent / "data" / "gpsd"
SEEDS = (4101, 4102, 4103)
"""Drives the tests write; not the seeds the figures in docs/receivers.md were measured on."""


@pytest.mark.parametrize("seed", SEEDS)
def test_an_rtk_logger_is_told_by_its_white_centimetre_noise(seed: int) -> None:
    choice = choose_profile(epochs_of(drive_nmea(synthesize_drive(seed, 1.0, "hdd-like"), 10.0)))
    assert (choice.profile, choice.rule) == ("hdd-like", "noise"), choice
    assert choice.fixes <= NOISE_DIFFERENCES + 3  # seconds, not minutes


@pytest.mark.parametrize("seed", SEEDS)
def test_a_consumer_receiver_is_told_by_its_metre_level_noise(seed: int) -> None:
    choice = choose_profile(epochs_of(drive_nmea(synthesize_drive(seed, 1.0, "consumer"), 10.0)))
    assert (choice.profile, choice.rule) == ("consumer", "noise"), choice


def test_a_receiver_reporting_an_rtk_fix_is_hdd_like_from_its_first_fix() -> None:
    drive = synthesize_drive(SEEDS[0], 1.0, "hdd-like")
    for quality in (4, 5):
        choice = choose_profile(epochs_of(drive_nmea(drive, 10.0, quality=quality)))
        assert (choice.profile, choice.rule, choice.fixes) == ("hdd-like", "rtk-quality", 1)


def test_the_receivers_own_sigma_decides_before_the_noise_of_its_positions() -> None:
    drive = synthesize_drive(SEEDS[0], 1.0, "hdd-like")
    fine = choose_profile(epochs_of(drive_nmea(drive, 10.0,
                                               extra=lambda u: format_gst(u, 0.02, 0.015, 0.04))))
    assert (fine.profile, fine.rule) == ("hdd-like", "gst"), fine
    # a receiver that says it is good to 2 m is judged as one, however smooth it looks
    coarse = choose_profile(epochs_of(drive_nmea(drive, 10.0,
                                                 extra=lambda u: format_gst(u, 2.0, 1.5, 4.0))))
    assert (coarse.profile, coarse.rule) == ("consumer", "gst"), coarse
    assert "2.000 m" in coarse.reason


@pytest.mark.parametrize("rate_hz, profile", [(1.0, "phone"), (2.0, "consumer")])
def test_a_receiver_slower_than_five_hz_is_not_taken_for_rtk(rate_hz: float, profile: str) -> None:
    drive = synthesize_drive(SEEDS[1], 1.0, "hdd-like")
    choice = choose_profile(epochs_of(drive_nmea(drive, rate_hz)))
    assert (choice.profile, choice.rule) == (profile, "rate"), choice
    assert f"{rate_hz:g} Hz" in choice.reason


@pytest.mark.parametrize("seed", SEEDS)
def test_a_phone_receiver_is_told_by_its_rate_jittered_and_quantized_or_not(seed: int) -> None:
    drive = synthesize_drive(seed, 1.0, "phone")
    for logged in (drive, as_logged(drive, jitter_max_s=0.05, quantum_deg=1e-4)):
        choice = choose_profile(epochs_of(receiver_nmea(logged)))
        assert (choice.profile, choice.rule) == ("phone", "rate"), choice
        assert choice.reason.endswith("Hz fixes, GGA fix quality 1 (no RTK fix): a 1 Hz-class "
                                      "receiver (slower than 2 Hz)")
        assert choice.fixes == 6  # NON_RTK_S of 1 Hz fixes


def test_a_1_hz_receiver_that_says_rtk_is_hdd_like_not_phone() -> None:
    drive = synthesize_drive(SEEDS[0], 1.0, "hdd-like")
    fixed = choose_profile(epochs_of(drive_nmea(drive, 1.0, quality=4)))
    assert (fixed.profile, fixed.rule) == ("hdd-like", "rtk-quality"), fixed
    fine = choose_profile(epochs_of(drive_nmea(drive, 1.0,
                                               extra=lambda u: format_gst(u, 0.02, 0.02, 0.04))))
    assert (fine.profile, fine.rule) == ("hdd-like", "gst"), fine
    converging = epochs_of(drive_nmea(drive, 1.0, quality=1, seconds=3.0))
    choice = choose_profile(converging + epochs_of(drive_nmea(drive, 1.0, quality=4))[4:])
    assert (choice.profile, choice.rule) == ("hdd-like", "rtk-quality"), choice


def test_positions_on_a_coarse_grid_cannot_show_rtk_grade_noise() -> None:
    # 4 decimals of a minute: steps of 0.19 m north, which hide centimetres of noise
    drive = synthesize_drive(SEEDS[2], 1.0, "hdd-like")
    choice = choose_profile(epochs_of(drive_nmea(drive, 10.0, minute_decimals=4)))
    fine = choose_profile(epochs_of(drive_nmea(drive, 10.0, minute_decimals=6)))
    assert fine.profile == "hdd-like"
    assert (choice.profile, choice.rule) == ("consumer", "noise"), choice
    assert choice.reason.endswith("hide RTK-grade noise")


def test_without_evidence_it_falls_back_to_consumer_within_its_bound() -> None:
    """Fixes that are never evenly spaced (a logger polling at 0.1 and 0.2 s in turn) give no
    noise estimate: after DECIDE_WITHIN_S seconds of them, consumer."""
    start = datetime(2026, 12, 21, 12, tzinfo=UTC).timestamp()
    times = start + np.cumsum(np.tile([0.1, 0.2], 150))
    lines = "".join(format_rmc(datetime.fromtimestamp(float(t), tz=UTC), 48.1, 11.5, 10.0, 0.0)
                    for t in times)
    chooser = ProfileChooser()
    choice = next(c for e in epochs_of(lines.encode()) if (c := chooser.observe(e)) is not None)
    assert (choice.profile, choice.rule) == ("consumer", "nothing"), choice
    assert DECIDE_WITHIN_S <= (choice.fixes - 1) * 0.15 <= DECIDE_WITHIN_S + 0.2


def test_the_choice_is_kept_for_the_run() -> None:
    drive = synthesize_drive(SEEDS[0], 1.0, "consumer")
    chooser = ProfileChooser()
    first = [c for e in epochs_of(drive_nmea(drive, 10.0)) if (c := chooser.observe(e))][0]
    later = epochs_of(drive_nmea(synthesize_drive(SEEDS[0], 1.0, "hdd-like"), 10.0, quality=4))
    assert all(chooser.observe(e) is first for e in later)
    assert chooser.finish() is first


def test_epochs_without_a_fix_are_counted_but_are_no_evidence() -> None:
    start = datetime(2026, 12, 21, 12, tzinfo=UTC)
    no_fix = "".join(format_gga(start.replace(second=k), None, None, fix_valid=False)
                     for k in range(20))
    chooser = ProfileChooser()
    assert all(chooser.observe(e) is None for e in epochs_of(no_fix.encode()))
    assert (chooser.epochs, chooser.fixes) == (20, 0)
    ended = chooser.finish()
    assert (ended.profile, ended.rule) == ("consumer", "nothing")
    assert "undecided after 0 valid fixes" in ended.reason


@pytest.mark.parametrize("name", ["bundg_zeus_9.nmea", "tn204.nmea"])
def test_the_gpsd_corpus_receivers_are_1_hz_class(name: str) -> None:
    """Real receivers (a chartplotter, a SiRF-II puck) at 1 Hz with GGA quality 1: phone."""
    choice = choose_profile(epochs_of((GPSD / name).read_bytes()))
    assert (choice.profile, choice.rule) == ("phone", "rate"), choice


def test_gps_check_says_what_auto_would_pick_and_why(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    rtk = tmp_path / "rtk.nmea"
    rtk.write_bytes(drive_nmea(synthesize_drive(SEEDS[0], 1.0, "hdd-like"), 10.0, quality=4))
    assert cli.main(["gps-check", str(rtk)]) == 0
    line = [x for x in capsys.readouterr().out.splitlines() if x.startswith("auto profile:")]
    assert line == ["auto profile: hdd-like (rtk-quality: GGA fix quality 4 (RTK fixed); decided "
                    "after 1 valid fixes)"]
    assert cli.main(["gps-check", "--json", str(GPSD / "bundg_zeus_9.nmea")]) == 0
    auto = json.loads(capsys.readouterr().out)["auto_profile"]
    assert (auto["profile"], auto["rule"], auto["fixes"]) == ("phone", "rate", 6)
    assert auto["reason"] == ("1 Hz fixes, GGA fix quality 1 (no RTK fix): a 1 Hz-class "
                              "receiver (slower than 2 Hz)")


def test_a_receiver_that_says_its_fix_is_not_rtk_is_consumer_however_quiet_its_positions() -> None:
    # an RTK drive's centimetre noise, but GGA says a plain GPS fix: what the receiver says
    # of itself wins over a guess from its noise (a consumer receiver smoothing its positions)
    drive = synthesize_drive(SEEDS[0], 1.0, "hdd-like")
    choice = choose_profile(epochs_of(drive_nmea(drive, 10.0, quality=1)))
    assert (choice.profile, choice.rule) == ("consumer", "fix-quality"), choice
    assert choice.fixes == 51  # 5 s of 10 Hz fixes: time for a converging RTK receiver to say so


def test_an_rtk_receiver_that_reaches_its_rtk_fix_within_the_wait_is_hdd_like() -> None:
    drive = synthesize_drive(SEEDS[0], 1.0, "hdd-like")
    converging = epochs_of(drive_nmea(drive, 10.0, quality=1, seconds=3.0))
    fixed = epochs_of(drive_nmea(drive, 10.0, quality=4))[31:]
    choice = choose_profile(converging + fixed)
    assert (choice.profile, choice.rule) == ("hdd-like", "rtk-quality"), choice
