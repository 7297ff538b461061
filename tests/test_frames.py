"""CAN frames: the DBC, cantools encoding with saturation, the rolling counter and the CRC."""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import pytest

from gpsguard.artifacts import bundled_path
from gpsguard.core.alarm import AlarmState
from gpsguard.core.detector import AttackType
from gpsguard.frames import (
    ALARM_STATE_CODES,
    ALERT,
    STATUS,
    CounterChecker,
    DaemonState,
    FrameCodec,
    FrameError,
    crc8_j1850,
    frame_crc,
)

REPO_DBC = Path(__file__).resolve().parent.parent / "dbc" / "gpsguard.dbc"

# the example of docs/can-frames.md, packed by hand from the layout table
EXAMPLE_ALERT = bytes.fromhex("ba30d204c4121905")
EXAMPLE_CRC_INPUT = bytes.fromhex("a00530d204c4121905")
EXAMPLE_STATUS = bytes.fromhex("7140030000000b00")


def send_alert(codec: FrameCodec, attack: AttackType = AttackType.OVERSHOOT,
               displacement_error_m: float = 12.34, speed_error_mps: float = 3.2,
               epsilon_m: float = 0.75, score: float = 2.5, active: bool = True,
               alarm_state: AlarmState = AlarmState.RAISED) -> can.Message:
    return codec.alert(attack, displacement_error_m, speed_error_mps, epsilon_m, score, active,
                       alarm_state)


def send_status(codec: FrameCodec, state: DaemonState = DaemonState.GPS_UNAVAILABLE,
                bad_nmea: int = 17, bad_can: int = 1234, dropped: int = 9, gps_fix: bool = False,
                alarm_state: AlarmState = AlarmState.RAISED, log_lost: int = 3) -> can.Message:
    return codec.status(state, bad_nmea, bad_can, dropped, gps_fix, alarm_state, log_lost)


def resent(msg: can.Message, arbitration_id: int) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=msg.data, is_extended_id=False, dlc=8)


def test_crc8_j1850_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize(("data", "crc"), [
    ("00000000", 0x59), ("f20183", 0x37), ("0faa0055", 0x79), ("00ff5511", 0xB8),
    ("332255aabbccddeeff", 0xCB), ("926b55", 0x8C), ("ffffffff", 0x74),
])
def test_crc8_j1850_matches_the_autosar_crc_library_vectors(data: str, crc: int) -> None:
    assert crc8_j1850(bytes.fromhex(data)) == crc


def test_frame_crc_covers_id_low_byte_id_high_byte_then_bytes_1_to_7() -> None:
    assert frame_crc(0x5A0, EXAMPLE_ALERT) == crc8_j1850(EXAMPLE_CRC_INPUT) == 0xBA


def test_alert_bytes_match_the_documented_layout() -> None:
    msg = send_alert(FrameCodec())
    assert bytes(msg.data) == EXAMPLE_ALERT


def test_alert_round_trips() -> None:
    codec = FrameCodec()
    decoded = codec.decode(send_alert(codec))
    assert decoded == {
        "CRC": 0xBA, "COUNTER": 0, "ATTACK_TYPE": AttackType.OVERSHOOT, "ALARM_STATE": 2,
        "DISPLACEMENT_ERROR": pytest.approx(12.34), "SPEED_ERROR": pytest.approx(3.2),
        "EPSILON": pytest.approx(0.75), "SCORE": pytest.approx(2.5), "ACTIVE": 1, "crc_ok": True,
    }


def test_status_round_trips() -> None:
    codec = FrameCodec()
    msg = send_status(codec)
    decoded = codec.decode(msg)
    assert decoded.pop("CRC") == msg.data[0] == frame_crc(0x5A1, msg.data)
    assert decoded == {"COUNTER": 0, "STATE": DaemonState.GPS_UNAVAILABLE, "BAD_NMEA": 17,
                       "BAD_CAN": 1234, "DROPPED": 9, "GPS_FIX": 0, "ALARM_LATCHED": 1,
                       "ALARM_STATE": 2, "RECEIVER_NOISY": 0, "LOG_LOST": 3, "crc_ok": True}
    assert msg.data[7] == 3  # byte 7, as docs/can-frames.md lays it out


def test_status_bytes_match_the_documented_example() -> None:
    msg = send_status(FrameCodec(), DaemonState.SPOOFING, bad_nmea=3, bad_can=0, dropped=0,
                      gps_fix=True, alarm_state=AlarmState.RAISED, log_lost=0)
    assert bytes(msg.data) == EXAMPLE_STATUS


def test_status_flags_a_noisy_receiver_in_byte_6_bit_7() -> None:
    codec = FrameCodec()
    quiet = codec.status(DaemonState.OK, 0, 0, 0, True, AlarmState.CALM)
    noisy = codec.status(DaemonState.OK, 0, 0, 0, True, AlarmState.CALM, receiver_noisy=True)
    assert bytes(noisy.data)[6] ^ bytes(quiet.data)[6] == 0x80
    assert codec.decode(noisy)["RECEIVER_NOISY"] == 1 and codec.decode(noisy)["crc_ok"]


@pytest.mark.parametrize(("state", "code", "latched"), [
    (AlarmState.CALM, 0, 0), (AlarmState.PENDING, 1, 0), (AlarmState.RAISED, 2, 1),
    (AlarmState.CLEARING, 3, 1), (AlarmState.UNVERIFIED, 4, 0)])
def test_both_frames_send_the_alarm_state_by_its_documented_value(state: AlarmState, code: int,
                                                                 latched: int) -> None:
    codec = FrameCodec()
    status = codec.decode(send_status(codec, alarm_state=state))
    assert (status["ALARM_STATE"], status["ALARM_LATCHED"]) == (code, latched)
    assert codec.decode(send_alert(codec, alarm_state=state))["ALARM_STATE"] == code


@pytest.mark.parametrize("frame", ["GPSGUARD_ALERT", "GPSGUARD_STATUS"])
def test_the_dbc_names_every_alarm_state_by_its_code(frame: str) -> None:
    db = cantools.database.load_file(str(REPO_DBC), strict=True)
    assert isinstance(db, cantools.database.can.Database)
    signal = db.get_message_by_name(frame).get_signal_by_name("ALARM_STATE")
    assert signal.choices is not None
    assert {code: str(name) for code, name in signal.choices.items()} == {
        code: state.value for state, code in ALARM_STATE_CODES.items()}
    assert signal.maximum is not None and signal.maximum >= max(ALARM_STATE_CODES.values())
    assert set(ALARM_STATE_CODES) == set(AlarmState)


def test_values_are_quantised_to_the_nearest_step() -> None:
    codec = FrameCodec()
    msg = send_alert(codec, displacement_error_m=1.2349, speed_error_mps=0.076, score=0.04)
    decoded = codec.decode(msg)
    assert (decoded["DISPLACEMENT_ERROR"], decoded["SPEED_ERROR"], decoded["SCORE"]) == \
        pytest.approx((1.23, 0.1, 0.0))


def test_out_of_range_alert_values_saturate_instead_of_raising() -> None:
    codec = FrameCodec()
    msg = send_alert(codec, displacement_error_m=1e6, speed_error_mps=float("inf"), epsilon_m=-3.0,
                     score=1e9)
    decoded = codec.decode(msg)
    assert decoded["DISPLACEMENT_ERROR"] == pytest.approx(40.95)
    assert decoded["SPEED_ERROR"] == pytest.approx(51.15)
    assert decoded["EPSILON"] == 0.0
    assert decoded["SCORE"] == pytest.approx(25.5)
    assert decoded["crc_ok"] is True


def test_status_counts_saturate() -> None:
    codec = FrameCodec()
    decoded = codec.decode(send_status(codec, bad_nmea=10**9, bad_can=4096, dropped=-1,
                                       log_lost=300))
    assert (decoded["BAD_NMEA"], decoded["BAD_CAN"], decoded["DROPPED"], decoded["LOG_LOST"]) == \
        (4095, 4095, 0, 255)


def test_nan_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match=r"GPSGUARD_ALERT\.EPSILON: value is NaN"):
        send_alert(FrameCodec(), epsilon_m=float("nan"))


def test_each_frame_counts_0_to_15_then_wraps_to_0_on_its_own_counter() -> None:
    codec = FrameCodec()
    alerts = [codec.decode(send_alert(codec))["COUNTER"] for _ in range(18)]
    status = codec.decode(send_status(codec))["COUNTER"]
    assert alerts == [*range(16), 0, 1]
    assert status == 0


def test_counter_checker_accepts_a_sequence_across_the_wrap() -> None:
    checker = CounterChecker()
    results = [checker.check(c) for c in (13, 14, 15, 0, 1)]
    assert all(r.ok for r in results)
    assert (checker.lost_total, checker.repeated_total) == (0, 0)


def test_counter_checker_flags_a_skipped_and_a_repeated_counter() -> None:
    checker = CounterChecker()
    checker.check(14)
    skipped = checker.check(1)  # 15 and 0 missing
    repeated = checker.check(1)
    assert (skipped.lost, skipped.repeated) == (2, False)
    assert (repeated.lost, repeated.repeated) == (0, True)
    assert (checker.lost_total, checker.repeated_total) == (2, 1)


def test_counter_checker_starts_over_after_reset() -> None:
    checker = CounterChecker()
    checker.check(3)
    checker.reset()
    assert checker.check(9).ok
    with pytest.raises(ValueError, match="outside 0..15"):
        checker.check(16)


def test_counter_checker_follows_the_codec() -> None:
    codec, checker = FrameCodec(), CounterChecker()
    frames = [send_alert(codec) for _ in range(40)]
    del frames[20]
    results = [checker.check(int(codec.decode(f)["COUNTER"])) for f in frames]
    assert [i for i, r in enumerate(results) if not r.ok] == [20]


@pytest.mark.parametrize("index", range(8))
def test_a_corrupted_byte_fails_the_crc(index: int) -> None:
    codec = FrameCodec()
    msg = send_alert(codec)
    msg.data[index] ^= 0x10
    assert codec.decode(msg)["crc_ok"] is False


def test_an_alert_resent_under_the_status_id_fails_the_crc() -> None:
    codec = FrameCodec()
    msg = send_alert(codec)
    assert codec.decode(resent(msg, codec.status_id))["crc_ok"] is False


def test_a_frame_copied_to_a_retargeted_id_fails_the_crc() -> None:
    default, moved = FrameCodec(), FrameCodec(alert_id=0x600, status_id=0x601)
    alert = send_alert(default)
    status = send_status(default)
    assert moved.decode(resent(alert, 0x600))["crc_ok"] is False
    assert moved.decode(resent(status, 0x601))["crc_ok"] is False


def test_ids_are_configurable_and_the_crc_follows_them() -> None:
    codec = FrameCodec(alert_id=0x123, status_id=0x124)
    alert = send_alert(codec)
    status = send_status(codec)
    assert (alert.arbitration_id, status.arbitration_id) == (0x123, 0x124)
    assert (codec.alert_id, codec.status_id) == (0x123, 0x124)
    assert codec.decode(alert)["crc_ok"] and codec.decode(status)["crc_ok"]
    assert alert.data[0] == frame_crc(0x123, alert.data) != frame_crc(0x5A0, alert.data)
    with pytest.raises(FrameError, match="0x5A0: not a gpsguard frame"):
        codec.decode(resent(alert, 0x5A0))


def test_default_ids() -> None:
    codec = FrameCodec()
    assert (codec.alert_id, codec.status_id) == (0x5A0, 0x5A1)
    assert codec.speed_frame(0.0).arbitration_id == 0x5B0
    assert codec.yaw_rate_frame(0.0).arbitration_id == 0x5B1


@pytest.mark.parametrize(("alert_id", "status_id", "message"), [
    (0x800, None, "not an 11-bit CAN id"),
    (0x5A1, None, "used twice after re-targeting: 0x5A1"),
    (None, 0x5B0, "used twice after re-targeting: 0x5B0"),
])
def test_bad_ids_are_refused(alert_id: int | None, status_id: int | None, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        FrameCodec(alert_id=alert_id, status_id=status_id)


def test_input_frames_decode_back() -> None:
    codec = FrameCodec()
    speed = codec.speed_frame(123.45)
    yaw = codec.yaw_rate_frame(-12.34)
    assert codec.decode(speed) == {"SPEED": pytest.approx(123.45)}
    assert codec.decode(yaw) == {"YAW_RATE": pytest.approx(-12.34)}
    # 12345 = 0x3039 and -1234 = 0xFB2E, little-endian in bytes 0-1
    assert bytes(speed.data) == bytes.fromhex("3930000000000000")
    assert bytes(yaw.data) == bytes.fromhex("2efb000000000000")


def test_input_frames_saturate() -> None:
    codec = FrameCodec()
    assert codec.decode(codec.speed_frame(-5.0)) == {"SPEED": 0.0}
    assert codec.decode(codec.speed_frame(1e4)) == {"SPEED": pytest.approx(655.35)}
    assert codec.decode(codec.yaw_rate_frame(-1e4)) == {"YAW_RATE": pytest.approx(-327.68)}


def test_every_frame_is_a_classic_standard_frame_of_8_bytes() -> None:
    codec = FrameCodec()
    frames = [send_alert(codec), send_status(codec),
              codec.speed_frame(50.0), codec.yaw_rate_frame(3.0)]
    assert all(not f.is_extended_id and not f.is_fd and f.dlc == 8 and len(f.data) == 8
               for f in frames)


def test_decode_refuses_frames_that_are_not_ours() -> None:
    codec = FrameCodec()
    alert = send_alert(codec)
    with pytest.raises(FrameError, match="not a classic standard data frame"):
        codec.decode(can.Message(arbitration_id=0x5A0, data=alert.data, is_extended_id=True))
    with pytest.raises(FrameError, match="4 data bytes, expected 8"):
        codec.decode(can.Message(arbitration_id=0x5A0, data=alert.data[:4], is_extended_id=False))
    with pytest.raises(FrameError, match="0x7DF: not a gpsguard frame"):
        codec.decode(resent(alert, 0x7DF))


def test_the_dbc_loads_strictly_with_the_documented_ids_and_cycles() -> None:
    db = cantools.database.load_file(str(REPO_DBC), strict=True)
    assert isinstance(db, cantools.database.can.Database)
    assert {m.name: (m.frame_id, m.length, m.cycle_time) for m in db.messages} == {
        ALERT: (0x5A0, 8, 100), STATUS: (0x5A1, 8, 1000),
        "GPSGUARD_SPEED": (0x5B0, 8, None), "GPSGUARD_YAW_RATE": (0x5B1, 8, None),
    }
    assert all(s.byte_order == "little_endian" and s.comment for m in db.messages for s in m.signals)


def test_the_dbc_value_tables_are_the_python_enums() -> None:
    db = cantools.database.load_file(str(REPO_DBC), strict=True)
    assert isinstance(db, cantools.database.can.Database)
    attack = db.get_message_by_name(ALERT).get_signal_by_name("ATTACK_TYPE").choices
    state = db.get_message_by_name(STATUS).get_signal_by_name("STATE").choices
    assert attack is not None and state is not None
    assert {k: str(v) for k, v in attack.items()} == {int(a): a.label for a in AttackType}
    assert {k: str(v) for k, v in state.items()} == {int(s): s.label for s in DaemonState}


def test_the_package_copy_of_the_dbc_is_the_repo_dbc() -> None:
    assert bundled_path("gpsguard.dbc").read_bytes() == REPO_DBC.read_bytes()


def test_a_codec_loads_the_repo_dbc_too() -> None:
    codec = FrameCodec(REPO_DBC)
    assert bytes(send_alert(codec).data) == EXAMPLE_ALERT
