"""Clock faults: GPS week rollover, a leap second, wall-clock steps — no alarm, no crash.

The daemon times everything on the monotonic clock. GPS epochs are placed on it from their
UTC time of day (``timebase.UtcTracker``) and CAN frames from their stamps, which SocketCAN
takes from the wall clock (``timebase.OffsetTracker``); the wall clock itself only labels
records. These tests replay a drive into the in-process daemon with its NMEA rewritten
(dates 1024 weeks back, a 23:59:60) and its CAN stamps stepped like a wall clock that NTP or
an operator set, and check the verdicts on the bus (ALERT, STATUS).
"""

from __future__ import annotations

import calendar
import math
import time
from collections import deque
from datetime import UTC, date, datetime, timedelta
from pathlib import Path
from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_can_stale import DaemonBus, run_wrapped

from gpsguard.frames import DaemonState, FrameCodec
from gpsguard.nmea import NmeaReader
from gpsguard.runtime.clock import ScaledClock
from gpsguard.runtime.timebase import SlidingMin, UtcTracker
from gpsguard_tools import demo
from gpsguard_tools.nmea_writer import format_rmc, with_checksum
from gpsguard_tools.replay import Replayer, drive_events
from gpsguard_tools.replay_cli import attacked_track
from gpsguard_tools.synth import synthesize_drive

SPEED = 5.0
ROLLOVER = timedelta(weeks=1024)
LEAP_AT_S = 40.0
"""Drive seconds from the first epoch to the leap second 23:59:60."""
WALL_STEPS = ((60.0, -3600.0), (90.0, +7200.0))
"""(drive seconds from the start, step of the wall clock in s): NTP or an operator setting it."""


class Relabel:
    """Rewrites each epoch's UTC time and date as a receiver with a week-rollover bug and a
    leap second would send them; the receiver's own clock (the true interval) is unchanged."""

    def __init__(self, first_epoch_s: float) -> None:
        self.first_epoch_s = first_epoch_s
        self.leap_s = first_epoch_s + LEAP_AT_S
        # the leap second ends the UTC day: midnight falls one second after it starts
        self.midnight_s = float(math.floor(self.leap_s / 86_400.0) * 86_400.0 + 86_400.0)

    def true_time(self, tod_text: str) -> float:
        tod = int(tod_text[0:2]) * 3600 + int(tod_text[2:4]) * 60 + float(tod_text[4:])
        day = math.floor(self.first_epoch_s / 86_400.0) * 86_400.0
        t = day + tod
        return t + 86_400.0 if t < self.first_epoch_s - 60.0 else t

    def label(self, t: float) -> tuple[str, date]:
        """(hhmmss.ss, date) the receiver sends for true time ``t``."""
        offset = round(t - self.leap_s, 2)
        if 0.0 <= offset < 1.0:
            day = datetime.fromtimestamp(self.midnight_s - 1.0, UTC).date()
            return f"2359{60 + offset:05.2f}", day
        # before the leap second UTC is the receiver's clock; after it, one second behind
        label_s = self.midnight_s + offset - (1.0 if offset >= 1.0 else 0.0)
        stamp = datetime.fromtimestamp(round(label_s, 2), UTC)
        return stamp.strftime("%H%M%S.") + f"{round(stamp.microsecond / 10_000):02d}", stamp.date()

    def __call__(self, _t_rel_s: float, data: bytes) -> bytes:
        out = []
        for line in data.decode("ascii").splitlines():
            fields = line[1:line.index("*")].split(",")
            tod, day = self.label(self.true_time(fields[1]))
            fields[1] = tod
            if fields[0].endswith("RMC"):
                fields[9] = (day - ROLLOVER).strftime("%d%m%y")  # 1024 weeks back
            out.append(with_checksum(",".join(fields)))
        return "".join(out).encode("ascii")


def test_the_relabelling_writes_a_leap_second_and_a_rolled_over_date() -> None:
    leap = calendar.timegm((2016, 12, 31, 12, 0, 0))  # labelled as 2016's real leap second
    relabel = Relabel(leap - LEAP_AT_S)
    labels = [relabel.label(leap + k / 10.0)[0] for k in (-1, 0, 9, 10, 11)]
    assert labels == ["235959.90", "235960.00", "235960.90", "000000.00", "000000.10"]
    assert relabel.label(leap)[1] == date(2016, 12, 31)
    assert relabel.label(leap + 1.0)[1] == date(2017, 1, 1)
    true_rmc = format_rmc(datetime.fromtimestamp(leap + 0.5, UTC), 37.39, -122.0, 10.0, 90.0)
    sent = relabel(0.0, true_rmc.encode()).decode()
    assert ",235960.50,A," in sent and ",170597," in sent  # 2016-12-31 − 1024 weeks = 1997-05-17
    reader = NmeaReader()
    epochs = reader.feed(sent.encode(), 0.0) + reader.flush(1.0)
    assert reader.stats.bad_sentences == 0
    assert [e.utc_time_s for e in epochs] == [86_400.5]


def test_utc_tracker_counts_the_leap_second_into_the_day() -> None:
    tracker = UtcTracker()
    times = [86_399.8, 86_399.9] + [86_400.0 + k / 10 for k in range(10)] + [0.0, 0.1, 0.2]
    mapped = [tracker.map(tod, 1000.0 + i * 0.1) for i, tod in enumerate(times)]
    steps = [round(b - a, 6) for a, b in zip(mapped, mapped[1:], strict=False)]
    assert steps == [0.1] * (len(times) - 1)  # 23:59:60 and 00:00:00 are a second apart
    assert tracker.resets == 0


def test_a_late_delivery_does_not_move_the_mapping_but_a_clock_step_does() -> None:
    from gpsguard.runtime.timebase import OffsetTracker

    tracker = OffsetTracker()
    wall0 = 1_800_000_000.0  # SocketCAN stamps: wall clock; receipt: monotonic
    mapped = [tracker.update(wall0 + k * 0.01, 50.0 + k * 0.01 + 0.002) for k in range(100)]
    assert mapped[-1] == pytest.approx(50.0 + 0.99 + 0.002)
    # five frames delivered 2 s late (a stalled machine): still placed at their stamps' time
    late = [tracker.update(wall0 + 1.0 + k * 0.01, 53.0 + k * 0.01) for k in range(5)]
    assert late[0] == pytest.approx(51.002) and tracker.resets == 0
    # the wall clock is set back an hour (NTP, an operator): the very next frame re-maps
    stepped = tracker.update(wall0 - 3600.0 + 1.06, 51.062)
    assert tracker.resets == 1 and stepped == pytest.approx(51.062)
    # and forward two hours
    forward = tracker.update(wall0 + 7200.0 + 1.07, 51.072)
    assert tracker.resets == 2 and forward == pytest.approx(51.072)


class SteppedWall(can.BusABC):
    """The sender's bus, with CAN stamps taken from a wall clock that is stepped."""

    def __init__(self, inner: can.BusABC, start_s: float) -> None:
        self.inner = inner
        self.start_s = start_s
        self.stepped = 0
        self.channel_info = "stepped wall clock"
        super().__init__(channel="stepped")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        shift = sum(step for at, step in WALL_STEPS if msg.timestamp - self.start_s >= at)
        msg.timestamp += shift
        self.stepped += shift != 0.0
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


@pytest.mark.slow
def test_week_rollover_leap_second_and_wall_clock_steps_raise_no_alarm(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    drive = synthesize_drive(77, 2.5)
    track = attacked_track(drive, [], 10.0)
    start = float(track.t_s[0])
    events = list(drive_events(drive, track, FrameCodec()))

    buses: list[SteppedWall] = []

    class WallSteppingReplayer(Replayer):
        def __init__(self, bus: can.BusABC, *args: Any, **kwargs: Any) -> None:
            buses.append(SteppedWall(bus, start))
            super().__init__(buses[-1], *args, **kwargs)

    class WallSteppingClock(ScaledClock):
        def wall(self) -> float:  # the labels of records jump too
            shift = sum(step for at, step in WALL_STEPS if self.monotonic() - start >= at)
            return super().wall() + shift

    monkeypatch.setattr(demo, "Replayer", WallSteppingReplayer)
    monkeypatch.setattr(demo, "ScaledClock", WallSteppingClock)
    result = demo.run_events(tmp_path, SPEED, lambda ch, port, d: demo.demo_config_text(d, ch, port),
                             events, [], Relabel(start), announce=False)
    assert buses[0].stepped > 5000  # the daemon did get stepped stamps, 100 Hz for 60 s
    status = [(t - result.start_s, s) for t, s in result.capture.status]
    assert len(status) > 100
    assert all(s["BAD_NMEA"] == 0 and s["BAD_CAN"] == 0 and s["DROPPED"] == 0 for _, s in status)
    after_start = [(t, int(s["STATE"])) for t, s in status if t > 10.0]
    assert all(state == DaemonState.OK for _, state in after_start), [
        (round(t, 1), DaemonState(state).name) for t, state in after_start if state != DaemonState.OK]
    assert not any(s["ACTIVE"] for _, s in result.capture.alerts)
    assert result.false_alarms == 0
    assert not any((tmp_path / "faults").glob("faults.jsonl*"))  # nothing to log


def straight_drive_with_utc(utc_of: Any, seconds: float = 90.0, step_at_s: float = 1e9,
                            step_m: float = 0.0) -> list[Any]:
    """A car driving east at 15 m/s, CAN at 100 Hz, GPS at 10 Hz whose UTC label for true
    time t is ``utc_of(t)``; returns (true time, verdict) for every judged epoch."""
    from gpsguard.artifacts import bundled_path, gpsguard_monitor, load_model
    from gpsguard.core.geo import LocalFrame
    from gpsguard.nmea import GpsEpoch
    from gpsguard.runtime.pipeline import LivePipeline

    model = load_model(bundled_path("model.npz"))
    pipeline = LivePipeline(gpsguard_monitor(bundled_path("calibration.json"), model),
                            model, 0.25, 0.25)
    frame = LocalFrame(37.4, -122.0)
    out = []
    for i in range(int(seconds * 100)):
        t = i * 0.01
        pipeline.on_speed(t, 15.0 * 1.0175)  # the speedometer over-reads, as in training
        pipeline.on_yaw_rate(t, 0.0)
        if i % 10 == 5 and i > 10:
            fix_t = t - 0.05
            lat, lon = frame.to_lat_lon(15.0 * fix_t + (step_m if fix_t >= step_at_s else 0.0), 0.0)
            utc = utc_of(fix_t)
            result = pipeline.on_gps(GpsEpoch(
                utc_time_s=utc % 86_400.0, utc_date=None, valid=True, lat_deg=float(lat),
                lon_deg=float(lon), speed_mps=None, course_deg=None, satellites=12, hdop=0.8,
                fix_quality=1, sentence_types=("GGA", "RMC"), receive_s=t, raw_lines=()))
            if result is not None and result.verdict is not None:
                out.append((fix_t, result.verdict))
    return out


UTC0 = 43_200.0


@pytest.mark.parametrize(("name", "utc_of"), [
    ("steady", lambda t: UTC0 + t),
    # a receiver (or a spoofer) that jumps two hours ahead at 30 s and comes back at 31 s
    ("ahead for a second", lambda t: UTC0 + t + (7_200.0 if 30.0 <= t < 31.0 else 0.0)),
    # one that steps back an hour and stays there (a receiver reset to a stale time)
    ("an hour back", lambda t: UTC0 + t - (3_600.0 if t >= 30.0 else 0.0)),
])
def test_a_utc_jump_neither_alarms_nor_blinds_the_detector(name: str, utc_of: Any) -> None:
    verdicts = straight_drive_with_utc(utc_of, step_at_s=60.0, step_m=3.0)
    assert not any(v.anomalous for t, v in verdicts if t < 60.0), name
    # judging resumes: every second after the jump has verdicts again
    seconds_judged = {int(t) for t, _ in verdicts}
    assert set(range(35, 60)) <= seconds_judged, name
    # and a 3 m position jump at 60 s is still caught
    assert any(v.anomalous for t, v in verdicts if 60.0 <= t < 61.5), name


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.integers(1, 12), st.lists(st.one_of(st.floats(-1e3, 1e3), st.none()), max_size=200))
def test_sliding_min_is_the_min_of_the_last_window_values(window: int,
                                                          ops: list[float | None]) -> None:
    fast, slow = SlidingMin(window), deque[float](maxlen=window)
    for op in ops:  # None: clear
        if op is None:
            fast.clear()
            slow.clear()
            continue
        fast.append(op)
        slow.append(op)
        assert fast.min() == min(slow) and len(fast) == len(slow)


LAGGED_S = (5.0, 25.0)
"""Drive seconds (from the start) in which the daemon takes each frame ``LAG_S`` late."""
LAG_S = 0.5


class LaggingReceiver(DaemonBus):
    """The daemon's receive thread runs ``LAG_S`` behind the bus in ``LAGGED_S``: a starved
    process that still reads every frame, each late. (The demo's clock reads drive time, and
    the replayer keeps the frames' drive-time stamps.)"""

    lagged = 0

    def receive(self, timeout: float | None) -> can.Message | None:
        msg = self.inner.recv(timeout)
        if msg is not None and LAGGED_S[0] <= msg.timestamp - self.start_s < LAGGED_S[1]:
            self.lagged += 1
            wait_s = (msg.timestamp + LAG_S - self.clock.monotonic()) / self.clock.rate
            if wait_s > 0:
                time.sleep(wait_s)
        return msg


@pytest.mark.slow
def test_a_receive_thread_running_behind_does_not_move_the_can_mapping(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """For 20 s the daemon takes every frame 0.5 s after its stamp, across the car's
    take-off at 13 s. The frames' stamps place them, not when they were taken: no alarm.
    Before, the CAN offset was the smallest delay of the last 200 frames (1 s), so it took
    the lag in and the speedometer seemed to lag the GPS: a "stop" alarm at the take-off."""
    drive = synthesize_drive(12, 0.75)  # stands for 13 s, then pulls away
    bus, result = run_wrapped(tmp_path, monkeypatch, LaggingReceiver,
                              drive_events(drive, attacked_track(drive, [], 10.0), FrameCodec()),
                              2.0)
    assert isinstance(bus, LaggingReceiver) and bus.lagged > 3000  # 20 s of 200 frames a second
    assert result.false_alarms == 0 and not any(s["ACTIVE"] for _, s in result.capture.alerts)
    states = [int(s["STATE"]) for t, s in result.capture.status if t - result.start_s > 2.0]
    assert states and all(s == DaemonState.OK for s in states), states
