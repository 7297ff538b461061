"""Fix times in the daemon are epoch times on its own clock, which the UTC mapping moves by
about a millisecond: a comparison "10 s back" must find the fix ``evaluate`` finds, whose
times sit on the 0.1 s grid."""

from __future__ import annotations

import numpy as np

from gpsguard.core.consistency.horizons import Anchor, Anchors


def _anchors(times: list[float]) -> Anchors:
    anchors = Anchors(60.0)
    for t in times:
        anchors.append(Anchor(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, t))
    return anchors


def test_a_millisecond_of_clock_mapping_finds_the_same_fix_ten_seconds_back() -> None:
    exact = [float(k) for k in range(120)]  # a 1 Hz receiver, offline
    moved = [t + d for t, d in zip(exact, np.random.default_rng(7).uniform(-1.5e-3, 1.5e-3,
                                                                              120), strict=True)]
    offline, daemon = _anchors(exact), _anchors(moved)
    for k in range(10, 120):
        want = offline.at_least(10.0, exact[k])
        got = daemon.at_least(10.0, moved[k])
        assert want is not None and got is not None
        assert want.clock_s == k - 10
        assert abs(got.clock_s - (k - 10)) < 0.01, (k, got.clock_s)
        assert daemon.oldest_within(10.0, moved[k]).clock_s == got.clock_s


def test_the_next_epoch_is_still_too_young() -> None:
    anchors = _anchors([0.0, 0.1, 0.2])  # a 10 Hz receiver
    found = anchors.at_least(0.2, 0.2)
    assert found is not None and found.t_s == 0.0
    assert anchors.at_least(0.3, 0.2) is None
