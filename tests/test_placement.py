"""Every fix placed on its 0.1 s epoch (core.placement): the one rule of the daemon and evaluate."""

from __future__ import annotations

import numpy as np
import pytest

from gpsguard.core.placement import Drop, EpochMover, EpochPlacer

T0 = 1_700_000_000.0
"""Today's unix seconds: float64 times carry errors of a few 1e-7 s."""


def place_all(times: list[float], restart_after_steps: int | None = None) -> list[tuple]:
    placer = EpochPlacer(restart_after_steps)
    out = []
    for t in times:
        p = placer.place(T0 + t)
        out.append((p.epoch, p.drop, p.steps) if p.drop is None else (p.drop,))
    return out


@pytest.mark.parametrize("period_s", [0.1, 0.2, 0.5, 1.0, 1.2])
def test_a_receiver_on_the_grid_has_every_fix_placed_as_it_is(period_s: float) -> None:
    placer = EpochPlacer()
    steps = round(period_s / 0.1)
    for i in range(50):
        p = placer.place(T0 + i * period_s)
        assert (p.epoch, p.steps, p.drop) == (i * steps, steps if i else 0, None)
        assert abs(p.offset_s) < 1e-6
    assert placer.counts.placed == 50 and placer.counts.read == 50


def test_a_jittered_1_hz_receiver_has_every_fix_on_the_epoch_nearest_its_stamp() -> None:
    rng = np.random.default_rng(11)
    t = np.cumsum(rng.uniform(0.98, 1.07, 400)) + rng.uniform(-0.05, 0.05, 400)
    placer = EpochPlacer()
    placements = [placer.place(T0 + float(x)) for x in t]
    assert all(p.placed for p in placements)
    stamps_cs = np.round((T0 + t) / 0.01).astype(np.int64)
    since_cs = stamps_cs - stamps_cs[0]
    nearest = np.ceil((since_cs - 5) / 10).astype(int)  # half-way: the earlier epoch
    assert [p.epoch for p in placements] == nearest.tolist()
    assert max(abs(p.offset_s) for p in placements) <= 0.05 + 1e-9


def test_a_fix_is_placed_by_its_10_ms_stamp_as_the_daemon_reads_it() -> None:
    """A logger's receive time 52 ms past an epoch is stamped 50 ms past it in NMEA, half-way:
    evaluate, given the receive time, places it where the daemon, given the stamp, does."""
    for fix_s in (0.152, 0.15):
        placer = EpochPlacer()
        placer.place(T0)
        p = placer.place(T0 + fix_s)
        assert (p.epoch, p.steps) == (1, 1)
        assert p.offset_s == pytest.approx(0.05, abs=1e-9)


def test_a_fix_half_way_goes_to_the_earlier_epoch() -> None:
    assert place_all([0.0, 0.15, 0.25]) == [(0, None, 0), (1, None, 1), (2, None, 1)]


def test_repeated_out_of_order_and_surplus_fixes_are_dropped_and_counted() -> None:
    placer = EpochPlacer()
    results = [placer.place(T0 + t) for t in (0.0, 0.1, 0.1, 0.05, 0.2, 0.23, 0.31)]
    assert [p.drop for p in results] == [None, None, Drop.REPEATED, Drop.OUT_OF_ORDER, None,
                                         Drop.DECIMATED, None]
    assert placer.counts.dropped() == {"repeated": 1, "out-of-order": 1, "decimated": 1}
    assert placer.counts.read == 7 and placer.counts.placed == 4


@pytest.mark.parametrize("rate_hz", [20.0, 50.0, 100.0])
def test_a_receiver_faster_than_10_hz_gives_each_epoch_the_fix_nearest_to_it(
        rate_hz: float) -> None:
    placer = EpochPlacer()
    placements = [placer.place(T0 + i / rate_hz) for i in range(int(30 * rate_hz))]
    placed = [p for p in placements if p.placed]
    assert [p.epoch for p in placed] == list(range(len(placed)))
    assert all(abs(p.offset_s) < 1e-6 for p in placed)
    assert placer.counts.decimated == len(placements) - len(placed)


def test_a_jittered_100_hz_logger_gives_each_epoch_a_fix_within_half_its_interval() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(6000) * 0.01 + rng.uniform(-0.002, 0.002, 6000)
    placer = EpochPlacer()
    placed = [p for p in (placer.place(T0 + float(x)) for x in t) if p.placed]
    assert len(placed) >= 599
    assert max(abs(p.offset_s) for p in placed) <= 0.007


def test_the_daemon_anchors_the_grid_afresh_after_a_gap_or_a_jump_back() -> None:
    placer = EpochPlacer(restart_after_steps=30)
    gap = placer.place(T0 + 0.03)
    assert (gap.epoch, gap.restart) == (0, False)
    late = placer.place(T0 + 3.5)  # 35 epochs on: the grid starts again at this fix
    assert (late.epoch, late.offset_s, late.restart) == (0, 0.0, True)
    assert placer.place(T0 + 3.62).epoch == 1
    back = placer.place(T0 - 100.0)
    assert (back.epoch, back.restart, placer.counts.jumps_back) == (0, True, 1)
    assert placer.counts.restarts == 2


def test_offline_one_grid_serves_the_whole_stream() -> None:
    assert place_all([0.0, 0.1, 5.02]) == [(0, None, 0), (1, None, 1), (50, None, 49)]


def test_a_fix_is_moved_to_its_epoch_along_the_gps_own_velocity() -> None:
    mover = EpochMover()
    assert mover.at_epoch(0.0, 0.0, 0.0, 0.0) == (0.0, 0.0)
    # 10 m east per second; this fix is 30 ms late for its epoch: moved 0.3 m back
    east, north = mover.at_epoch(1.03, 0.03, 10.3, 5.0)
    assert east == pytest.approx(10.3 - 0.03 * 10.3 / 1.03)
    assert north == pytest.approx(5.0 - 0.03 * 5.0 / 1.03)


def test_a_fix_within_1_ms_of_its_epoch_or_after_a_gap_is_used_as_it_is() -> None:
    mover = EpochMover()
    mover.at_epoch(0.0, 0.0, 0.0, 0.0)
    assert mover.at_epoch(1.0005, 0.0005, 10.0, 0.0) == (10.0, 0.0)
    assert mover.at_epoch(4.02, 0.02, 40.0, 0.0) == (40.0, 0.0)  # 3.0 s since the last
    mover.forget()
    assert mover.at_epoch(4.13, 0.03, 41.0, 0.0) == (41.0, 0.0)


def test_a_spoofed_track_is_moved_with_itself() -> None:
    """The movement uses the positions given, never the sensors: a track offset by a
    constant is moved by the same amount as the clean one."""
    clean, spoofed = EpochMover(), EpochMover()
    for t, offset, east in ((0.0, 0.0, 0.0), (1.04, 0.04, 10.0), (2.01, 0.01, 20.0),
                            (2.97, -0.03, 31.0)):
        a = clean.at_epoch(t, offset, east, 0.0)
        b = spoofed.at_epoch(t, offset, east + 50.0 * t, 7.0)
        assert b[1] == 7.0
        assert b[0] - a[0] == pytest.approx(50.0 * (t - offset))
