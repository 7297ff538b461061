"""Bad CAN input: every frame the decoder cannot use is counted by kind and dropped, never raised;
the count reaches STATUS.BAD_CAN; under bursts at 10 x the nominal input rate no input frame is
dropped and the daemon's own ALERT and STATUS frames keep going out (bad NMEA on the same run
reaches STATUS.BAD_NMEA). See docs/reliability.md.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gpsguard.artifacts import bundled_path
from gpsguard.core.detector import AttackType
from gpsguard.frames import FrameCodec
from gpsguard.runtime.can_input import BAD_KINDS, MAX_SPEED_MPS, MAX_YAW_RATE_RPS, CanDecoder, SignalSpec
from gpsguard_tools.attacks import AttackSpec
from gpsguard_tools.demo import demo_config_text, run_events
from gpsguard_tools.drive import Drive
from gpsguard_tools.replay import Event, drive_events
from gpsguard_tools.replay_cli import attacked_track
from gpsguard_tools.synth import synthesize_drive

FUZZ = settings(max_examples=2000, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])
DATA = Path(__file__).parent / "data"
SPEED_ID, YAW_ID = 0x5B0, 0x5B1


def generic_decoder() -> CanDecoder:
    db = cantools.database.load_file(bundled_path("gpsguard.dbc"), strict=False)
    return CanDecoder(db, SignalSpec("GPSGUARD_SPEED", "SPEED", "km/h"),
                      SignalSpec("GPSGUARD_YAW_RATE", "YAW_RATE", "deg/s"))


def toyota_decoder() -> CanDecoder:
    db = cantools.database.load_file(DATA / "comma2k19-rav4" / "toyota_subset.dbc", strict=False)
    return CanDecoder(db, SignalSpec("SPEED", "SPEED", "km/h"), SignalSpec("KINEMATICS", "YAW_RATE", "deg/s"))


DECODERS = {"generic": generic_decoder(), "toyota": toyota_decoder()}


@st.composite
def frames(draw: st.DrawFn, ids: list[int]) -> can.Message:
    extended = draw(st.booleans())
    arbitration_id = draw(st.sampled_from(ids) | st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    fd = draw(st.booleans())
    data = draw(st.binary(max_size=64 if fd else 8) | st.binary(min_size=8, max_size=8))
    flags = draw(st.sampled_from(["data", "data", "data", "error", "remote"]))
    dlc = draw(st.none() | st.integers(0, 15))
    return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=data, is_fd=fd,
                       is_error_frame=flags == "error", is_remote_frame=flags == "remote",
                       dlc=dlc, check=False)


@FUZZ
@given(st.sampled_from(sorted(DECODERS)), st.data())
def test_any_frame_gives_usable_samples_or_one_count_of_a_known_kind(name: str, data: st.DataObject) -> None:
    decoder = DECODERS[name]
    msg = data.draw(frames(decoder.frame_ids))
    before = dict(decoder.bad)
    samples = decoder.decode(msg)
    added = {k: decoder.bad[k] - before.get(k, 0) for k in decoder.bad if decoder.bad[k] != before.get(k, 0)}
    assert set(decoder.bad) <= set(BAD_KINDS)
    # this DBC has one configured signal per message: a frame is either used or counted once
    assert len(samples) + sum(added.values()) == 1, (msg, samples, added)
    for sample in samples:
        limit = MAX_SPEED_MPS if sample.kind == "speed" else MAX_YAW_RATE_RPS
        assert math.isfinite(sample.value) and abs(sample.value) <= limit + 1e-9


def test_a_frame_of_each_kind_is_counted_as_that_kind() -> None:
    decoder = generic_decoder()
    codec = FrameCodec()
    good = codec.speed_frame(50.0)
    cases = {
        "error_frame": can.Message(arbitration_id=SPEED_ID, is_error_frame=True, is_extended_id=False),
        "remote_frame": can.Message(arbitration_id=SPEED_ID, is_remote_frame=True, dlc=8,
                                    is_extended_id=False),
        "fd_frame": can.Message(arbitration_id=SPEED_ID, is_fd=True, data=bytes(12), is_extended_id=False),
        "unknown_id": can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False),
        "wrong_dlc": can.Message(arbitration_id=SPEED_ID, data=bytes(4), is_extended_id=False),
        "undecodable": can.Message(arbitration_id=SPEED_ID, data=bytes(2), dlc=8, is_extended_id=False,
                                   check=False),
        "out_of_range": can.Message(arbitration_id=SPEED_ID, data=b"\xff\xff" + bytes(6),
                                    is_extended_id=False),
    }
    assert set(cases) == set(BAD_KINDS)
    for kind, msg in cases.items():
        before = decoder.bad_total
        assert decoder.decode(msg) == [], kind
        assert decoder.bad[kind] == 1 and decoder.bad_total == before + 1, kind
    assert [s.kind for s in decoder.decode(good)] == ["speed"]


def test_regression_an_extended_frame_with_the_number_of_our_standard_id_is_not_ours() -> None:
    decoder = generic_decoder()
    alias = can.Message(arbitration_id=SPEED_ID, is_extended_id=True, data=bytes(8))
    assert decoder.decode(alias) == []
    assert decoder.bad["unknown_id"] == 1


def test_regression_the_all_ones_speed_is_out_of_range_not_655_kmh() -> None:
    decoder = generic_decoder()
    assert decoder.decode(can.Message(arbitration_id=SPEED_ID, data=b"\xff\xff" + bytes(6),
                                      is_extended_id=False)) == []
    top = decoder.decode(FrameCodec().speed_frame(MAX_SPEED_MPS * 3.6))
    assert top and top[0].value == pytest.approx(MAX_SPEED_MPS, abs=0.01)


def test_regression_a_dbc_range_the_signal_can_carry_is_enforced_a_placeholder_is_not() -> None:
    decoder = toyota_decoder()
    db = decoder.db
    speed = db.get_message_by_name("SPEED")
    # SPEED is [0|250] km/h in a 16-bit field that could carry 655.35: 251 km/h is refused
    assert decoder.decode(can.Message(arbitration_id=speed.frame_id, is_extended_id=False,
                                      data=speed.encode({"SPEED": 251.0, "ENCODER": 0, "CHECKSUM": 0},
                                                        strict=False))) == []
    assert decoder.bad["out_of_range"] == 1
    ok = decoder.decode(can.Message(arbitration_id=speed.frame_id, is_extended_id=False,
                                    data=speed.encode({"SPEED": 249.0, "ENCODER": 0, "CHECKSUM": 0})))
    assert ok[0].value == pytest.approx(249.0 / 3.6)
    # YAW_RATE is "[0|65535]" on a 10-bit field of -125..124.7 deg/s: a placeholder, so a right
    # turn (negative) still counts
    kinematics = db.get_message_by_name("KINEMATICS")
    right = kinematics.encode({"YAW_RATE": -20.0, "ACCEL_X": 0.0, "ACCEL_Y": 0.0}, strict=False)
    samples = decoder.decode(can.Message(arbitration_id=kinematics.frame_id, is_extended_id=False,
                                         data=right))
    assert samples and samples[0].value == pytest.approx(math.radians(-20.0), abs=math.radians(0.25))


# --- the daemon under bursts and junk ----------------------------------------------------------

BURSTS_S = ((6.0, 8.0), (14.0, 16.0), (22.0, 24.0))
"""Drive-time windows (s from the start) in which every input frame comes 10 times as often."""
JUNK_EVERY = 20
"""One junk frame after every 20th input frame, all through the drive."""


def junk(i: int, t: float) -> tuple[can.Message, bool]:
    """The i-th junk frame at drive time ``t``, and whether it passes the bus filter (our ids)."""
    kinds = [
        (can.Message(arbitration_id=SPEED_ID, data=bytes(4), is_extended_id=False), True),  # wrong DLC
        (can.Message(arbitration_id=YAW_ID, is_remote_frame=True, dlc=8, is_extended_id=False), True),
        (can.Message(arbitration_id=SPEED_ID, is_fd=True, data=bytes(16), is_extended_id=False), True),
        (can.Message(arbitration_id=YAW_ID, is_error_frame=True, is_extended_id=False), True),
        (can.Message(arbitration_id=SPEED_ID, data=b"\xff\xff" + bytes(6), is_extended_id=False), True),
        (can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False), False),  # not asked for
        (can.Message(arbitration_id=SPEED_ID, data=bytes(8), is_extended_id=True), False),  # extended
    ]
    msg, ours = kinds[i % len(kinds)]
    msg.timestamp = t
    return msg, ours


def stop_attack(drive: Drive) -> AttackSpec:
    """A fake drive-off at 5 m/s while the car stands (it starts at about 18 s), in the 2nd burst."""
    return AttackSpec("stop", float(drive.speed_t_s[0]) + 14.0, ramp_s=1.0, hold_s=2.5, magnitude=5.0)


def burst_events(drive: Drive, specs: list[AttackSpec]) -> tuple[list[Event], int, int]:
    """The drive's events with 10 x bursts and junk; (events, extra input frames, junk that is ours)."""
    track = attacked_track(drive, specs, 10.0)
    codec = FrameCodec()
    events = list(drive_events(drive, track, codec))
    start = events[0].t_s
    out: list[Event] = []
    extra = ours = n = 0
    previous: dict[int, Event] = {}
    for event in events:
        out.append(event)
        if event.kind != "can":
            continue
        msg = event.payload
        assert isinstance(msg, can.Message)
        last = previous.get(msg.arbitration_id)
        previous[msg.arbitration_id] = event
        if last is not None and any(a <= event.t_s - start < b for a, b in BURSTS_S):
            # 9 more copies of the previous value between the two frames: 10 x the rate
            step = (event.t_s - last.t_s) / 10
            prev_msg = last.payload
            assert isinstance(prev_msg, can.Message)
            for k in range(1, 10):
                copy = can.Message(arbitration_id=prev_msg.arbitration_id, data=prev_msg.data,
                                   is_extended_id=False)
                out.append(Event(last.t_s + k * step, event.order, "can", copy))
                extra += 1
        n += 1
        if n % JUNK_EVERY == 0:
            msg_junk, is_ours = junk(n // JUNK_EVERY, event.t_s)
            out.append(Event(event.t_s + 1e-4, event.order, "can", msg_junk))
            ours += is_ours
    out.sort()
    return out, extra, ours


@pytest.mark.slow
def test_bursts_at_10x_and_junk_frames_drop_nothing_of_ours_and_are_counted_in_status(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="gpsguard")
    drive = synthesize_drive(31, 0.5)
    specs = [stop_attack(drive)]
    events, extra, junk_ours = burst_events(drive, specs)
    bad_nmea = []

    def dirty_gps(t_rel_s: float, data: bytes) -> bytes:
        """Every 10th epoch: UBX binary (garbage, not a sentence) and one bad-checksum sentence first."""
        bad_nmea.append(t_rel_s)
        if len(bad_nmea) % 10:
            return data
        return b"\xb5\x62\x01\x07\x04\x00\x11\x22\x33\x44" + b"$GPRMC,120000.00,V*00\r\n" + data

    # at real time: a 10 x burst is 2,000 frames a second. At 2 x (4,000 a second, with the
    # replayer in this process) the 2026-12-17 machine's daemon sent ALERT at 7.97 Hz in one run
    result = run_events(tmp_path, 1.0, lambda channel, port, d: demo_config_text(d, channel, port),
                        events, specs, dirty_gps, announce=False)
    frames = sum(1 for e in events if e.kind == "can")
    print(f"CAN burst: {frames} frames sent, {extra} of them burst copies, {junk_ours} junk frames on "
          f"our ids; {len(result.capture.alerts)} ALERT frames; last STATUS {result.capture.status[-1][1]}")
    status = [s for _, s in result.capture.status]
    assert result.facts["frames"] == frames
    assert len(status) >= 0.8 * result.facts["duration_s"]  # STATUS kept going out at 1 Hz
    assert all(s["crc_ok"] for s in status)
    last = status[-1]
    assert last["DROPPED"] == 0  # no input frame lost from the daemon's queue
    assert last["BAD_CAN"] == junk_ours  # every junk frame of ours counted, nothing else
    assert last["BAD_NMEA"] == len(bad_nmea) // 10
    # the attack inside a burst is alerted, with its type, and the ALERT frames keep coming at
    # >= 10 Hz while it is active; neither junk nor bursts raise any other alarm
    assert [o.type_correct for o in result.outcomes] == [True] and result.false_alarms == 0
    assert [kind for _, kind in result.capture.onsets()] == [int(AttackType.STOP)]
    active = [t for t, a in result.capture.alerts if a["ACTIVE"]]
    assert all(a["crc_ok"] for _, a in result.capture.alerts)
    assert len(active) >= 0.8 * 10 * (active[-1] - active[0])
    assert [int(s["STATE"]) for s in status[-5:]] == [1] * 5  # OK: detection still running
    # each kind of junk that reached the decoder is logged once, with the frame, then only counted
    logged = [r.getMessage() for r in caplog.records if "bad CAN frame" in r.getMessage()]
    kinds = sorted(m.split("(")[1].split(")")[0] for m in logged)
    assert kinds == ["error_frame", "fd_frame", "out_of_range", "remote_frame", "wrong_dlc"], logged
    assert sum("bad NMEA sentence (checksum_error)" in r.getMessage() for r in caplog.records) == 1
