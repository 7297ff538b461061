"""The daemon's timers: absolute deadlines that do not drift, and a lag counter."""

from __future__ import annotations

import math

from gpsguard.runtime.scheduler import Scheduler


def test_deadlines_advance_by_the_period_from_the_last_deadline_not_from_now() -> None:
    scheduler = Scheduler()
    status = scheduler.timer(1.0)
    status.start(10.0)
    ran_at = []
    for now in (10.0, 10.3, 11.02, 11.5, 12.4, 13.0):  # the loop wakes a little late at times
        if status.due(now):
            ran_at.append(now)
            status.advance(now)
    assert ran_at == [10.0, 11.02, 12.4, 13.0]
    assert status.next_s == 14.0 and scheduler.lag == 0


def test_a_loop_more_than_a_period_behind_skips_ahead_and_counts_the_lag() -> None:
    scheduler = Scheduler()
    status = scheduler.timer(1.0)
    status.start(10.0)
    status.advance(13.5)  # stalled for 3.5 s: no burst of catch-up runs
    assert status.next_s == 14.5 and scheduler.lag == 1


def test_a_stopped_timer_is_never_due_and_the_next_wake_is_the_earliest_running_one() -> None:
    scheduler = Scheduler()
    alert, flush = scheduler.timer(0.1), scheduler.timer(0.05)
    assert scheduler.next_s() == math.inf and not alert.due(1e9) and not alert.running
    alert.start(5.0)
    flush.start(4.0)
    assert scheduler.next_s() == 4.0
    flush.stop()
    assert scheduler.next_s() == 5.0 and alert.running and not flush.running
