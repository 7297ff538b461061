"""clean_alarms: each stretch of alarmed verdicts is one alarm, with the check that raised it
(its figure against its threshold), when and why it cleared, and how long it lasted — an
alarm still up at the drive's end lasts up to that end; evaluate reports the time under
alarm and the longest alarm beside the count."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from gpsguard.core.alarm import AlarmState
from gpsguard.core.consistency import ConsistencyResult, HorizonResult
from gpsguard.core.detector import AttackType, Calibration, Detector
from gpsguard.core.monitor import Monitor, Verdict
from gpsguard_tools import hdd
from gpsguard_tools.clean_alarms import (
    STILL_RAISED,
    AlarmListing,
    CleanAlarm,
    raised_by,
    utc_text,
)
from gpsguard_tools.clean_alarms import main as clean_alarms_main
from gpsguard_tools.evaluate import CLEAN, ROWS, TaskResult, default_setup, run_task
from gpsguard_tools.report import build_report, report_markdown
from gpsguard_tools.synth import synthesize_drive

T0_S = 1_700_000_000.0
CALM = Verdict(T0_S, AttackType.NONE, 0.1, 0.01, 0.0, 0.2, 0.0, False, 10.0, 10.0, (1.0, 0.0),
               (1.0, 0.0), True)
CALIBRATION = Calibration(displacement_threshold_m=2.0, speed_threshold_mps=1.5, mu0_m=0.1,
                          sigma0_m=0.05, n0=100)


def _at(t_s: float, **changes: object) -> Verdict:
    return replace(CALM, t_s=T0_S + t_s, **changes)  # type: ignore[arg-type]


def _listed(verdicts: list[Verdict], end_s: float) -> list[CleanAlarm]:
    listing = AlarmListing("s", T0_S, Monitor(Detector(CALIBRATION)))
    for v in verdicts:
        listing.add(v)
    return listing.close(T0_S + end_s)


VERDICTS = [
    _at(0.1),
    # raised by a horizon, latched for 2 s, cleared with a reason
    _at(0.2, latched=AttackType.SMALL_BIAS, consistency_test="cusum", consistency_score=1.25,
        consistency_horizon_s=60.0, consistency_residual_m=4.5, alarm_state=AlarmState.RAISED),
    _at(2.2, latched=AttackType.SMALL_BIAS, alarm_state=AlarmState.RAISED),
    _at(2.3, cleared="gps agrees with the dead-reckoned track"),
    # a held step is no alarm
    _at(3.0, attack=AttackType.TURN_BY_TURN, step_held=True),
    # raised by the per-epoch displacement check, still up at the last verdict
    _at(5.0, attack=AttackType.TURN_BY_TURN, displacement_error_m=3.0, score=1.5),
    _at(9.0, latched=AttackType.TURN_BY_TURN),
]


def test_each_alarmed_stretch_is_one_alarm_and_one_still_up_lasts_to_the_drives_end() -> None:
    # the drive goes on 21 s past its last verdict (the GPS lost, the alarm still up)
    alarms = _listed(VERDICTS, end_s=30.0)
    assert [(a.onset_s, round(a.duration_s, 6), a.attack) for a in alarms] == [
        (pytest.approx(0.2), 2.1, "small_bias"), (5.0, 25.0, "turn_by_turn")]
    assert alarms[0].cleared_s == pytest.approx(2.3)
    assert alarms[0].ended == "gps agrees with the dead-reckoned track"
    assert alarms[1].cleared_s is None and alarms[1].ended == STILL_RAISED
    assert alarms[1].onset_utc == utc_text(T0_S + 5.0) == "2023-11-14T22:13:25.000Z"


def test_the_raiser_is_named_with_its_figure_against_its_threshold() -> None:
    horizon, per_epoch = (a.raised_by for a in _listed(VERDICTS, end_s=30.0))
    # no horizon result kept: the horizon's score is its figure over its threshold
    assert horizon.text() == ("the 60 s horizon's cusum test, its figure over its threshold: 1.25 "
                              "against 1, residual 4.50 m")
    assert per_epoch.text() == "the displacement check: 3 m against 2 m"
    speed = _listed([_at(1.0, attack=AttackType.OVERSHOOT, speed_error_mps=6.0)], end_s=2.0)
    assert speed[0].raised_by.text() == "the speed check: 6 m/s against 1.5 m/s"


def test_a_horizon_alarm_names_the_horizons_statistic_against_its_threshold() -> None:
    monitor = Monitor(Detector(CALIBRATION))
    ten_s = HorizonResult(10.0, 10.0, 31.0, 7.0, 140.0, 0.0, z=4.43, cusum=0.0, z_threshold=3.9)
    sixty_s = HorizonResult(60.0, 60.0, 12.0, 9.0, 800.0, 0.0, z=1.3, cusum=20.0, z_threshold=4.2)
    onset = _at(1.0, latched=AttackType.TURN_BY_TURN, consistency_horizon_s=10.0,
                consistency_test="z", consistency_score=4.43 / 3.9)
    monitor.last_consistency = ConsistencyResult((ten_s, sixty_s), 4.43 / 3.9, 10.0, "z")
    assert raised_by(onset, monitor).text() == ("the 10 s horizon's z test: 4.43 against 3.9, "
                                                "residual 31.00 m")
    monitor.last_consistency = ConsistencyResult((ten_s, sixty_s), 1.25, 60.0, "cusum")
    sixty = replace(onset, consistency_horizon_s=60.0, consistency_test="cusum")
    assert raised_by(sixty, monitor).text() == ("the 60 s horizon's cusum test: 20 against 16, "
                                                "residual 12.00 m")


def test_a_per_epoch_alarm_that_ends_says_the_checks_were_calm_again() -> None:
    alarms = _listed([_at(1.0, attack=AttackType.STOP, speed_error_mps=2.0), _at(1.1, score=0.25)],
                     end_s=2.0)
    assert alarms[0].ended == "the per-epoch checks calm again (score 0.25)"
    assert alarms[0].duration_s == pytest.approx(0.1)


def test_the_report_gives_the_time_under_alarm_and_the_longest_beside_the_count() -> None:
    alarms = _listed(VERDICTS, end_s=30.0)
    hours = 100.0 / 3600.0
    result = TaskResult([], {}, {row: alarms if row == "gpsguard" else [] for row in ROWS},
                        hours, 0)
    report = build_report([result], "hdd-like", ["s"], [], 1.0, {})
    clean = report["clean"]["gpsguard"]
    assert clean["false_alarms"] == 2
    assert clean["alarm_s"] == pytest.approx(27.1)
    assert clean["longest_alarm_s"] == pytest.approx(25.0)
    assert clean["alarm_fraction"] == pytest.approx(0.271)
    assert [a["ended"] for a in clean["alarms"]] == ["gps agrees with the dead-reckoned track",
                                                     STILL_RAISED]
    assert report["clean"]["paper"]["alarm_s"] == 0.0
    assert report["clean"]["paper"]["longest_alarm_s"] == 0.0
    text = report_markdown({**report, "timing": {"evaluate_seconds": 1.0, "epochs": 0,
                                                 "epochs_per_second_per_core": 0.0},
                            "machine": "m"})
    assert "| gpsguard | 2 in 0.03 h | 72.00 | 27.1 s (27.10 %) | 25.0 s | 0.0 s |" in text
    assert ("| s | 5.0 s | 2023-11-14T22:13:25.000Z | turn_by_turn | the displacement check: "
            "3 m against 2 m | still raised at the drive's end | 25.0 s | 0.0 s |") in text


UNVERIFIED_REASON = "unverified: the dead-reckoned track, 13 s old, can no longer tell the gps"
WENT_UNVERIFIED = [
    _at(0.1),
    # raised by a horizon, unverified after 2 s, the horizons rebuilt 6 s later
    _at(1.0, latched=AttackType.TURN_BY_TURN, consistency_test="z", consistency_score=1.1,
        consistency_horizon_s=10.0, alarm_state=AlarmState.RAISED),
    _at(3.0, cleared=UNVERIFIED_REASON, alarm_state=AlarmState.UNVERIFIED),
    _at(5.0, alarm_state=AlarmState.UNVERIFIED),
    _at(9.0, alarm_state=AlarmState.CALM),
    # raised again, unverified to the drive's end
    _at(12.0, latched=AttackType.TURN_BY_TURN, alarm_state=AlarmState.RAISED),
    _at(13.0, cleared=UNVERIFIED_REASON, alarm_state=AlarmState.UNVERIFIED),
]


def test_an_alarm_that_went_unverified_ends_there_and_its_unverified_time_is_apart() -> None:
    alarms = _listed(WENT_UNVERIFIED, end_s=20.0)
    assert [(a.onset_s, a.duration_s, a.cleared_s, a.unverified_s) for a in alarms] == [
        (1.0, pytest.approx(2.0), 3.0, pytest.approx(6.0)),
        (12.0, pytest.approx(1.0), 13.0, pytest.approx(7.0))]
    assert all(a.ended == UNVERIFIED_REASON for a in alarms)
    assert "; then unverified for 6.0 s" in alarms[0].line()
    result = TaskResult([], {}, {row: alarms if row == "gpsguard" else [] for row in ROWS},
                        20.0 / 3600.0, 0)
    clean = build_report([result], "phone", ["s"], [], 1.0, {})["clean"]["gpsguard"]
    assert clean["alarm_s"] == pytest.approx(3.0) and clean["unverified_s"] == pytest.approx(13.0)
    assert clean["longest_alarm_s"] == pytest.approx(2.0)


def test_evaluate_lists_an_alarm_that_never_clears_on_a_drive_the_receiver_does_not_fit(
        tmp_path: Path) -> None:
    # a consumer receiver judged with the hdd-like calibration: the alarm stays latched
    session = hdd.write_drive(synthesize_drive(5, 2.0, "consumer"), tmp_path / "s")
    result = run_task(default_setup(None, None, 1, 0), 0, str(session), CLEAN)
    alarms = result.clean_alarms["gpsguard"]
    last = alarms[-1]
    assert last.ended == STILL_RAISED and last.cleared_s is None
    drive_s = 3600.0 * result.clean_hours
    assert last.onset_s + last.duration_s == pytest.approx(drive_s)
    assert last.raised_by.figure > last.raised_by.threshold
    report = build_report([result], "consumer", ["s"], [], 1.0, {})
    clean = report["clean"]["gpsguard"]
    assert clean["false_alarms"] == len(alarms)
    assert clean["longest_alarm_s"] >= last.duration_s > 0.5 * drive_s
    assert clean["alarm_s"] <= drive_s


def test_the_command_lists_the_gpsguard_rows_alarms_and_the_time_under_alarm(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    drive = synthesize_drive(5, 2.0, "consumer")
    drive.metadata = {}  # no profile recorded: judged with the default, hdd-like
    hdd.write_drive(drive, tmp_path / "s")
    assert clean_alarms_main([str(tmp_path / "s")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-2].endswith(STILL_RAISED)
    assert lines[-1].startswith(f"{len(lines) - 1} alarms on 1 clean drives (0.03 h); longest ")
    assert clean_alarms_main([str(tmp_path / "missing")]) == 66
    assert capsys.readouterr().err.strip().endswith("missing: no such folder")
