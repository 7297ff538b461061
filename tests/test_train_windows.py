"""Training windows from receivers slower than the 0.1 s epoch: every window between two fixes
gets a target, and the targets of a span add up to the GPS displacement over it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gpsguard_tools.prepare import prepare_drive
from gpsguard_tools.synth import synthesize_drive
from gpsguard_tools.train import MAX_SPAN_WINDOWS, _span_targets, collect_windows


def _world(heading_rad: float, body: tuple[float, float]) -> tuple[float, float]:
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return c * body[0] - s * body[1], s * body[0] + c * body[1]


def test_one_window_gets_the_gps_displacement_in_its_body_frame() -> None:
    features = np.zeros(40)
    [(_, target)] = _span_targets([(features, 0.3, np.array([9.0, 9.0]))], 1.0, 2.0)
    assert _world(0.3, target) == pytest.approx((1.0, 2.0))


def test_a_span_shares_what_dead_reckoning_misses_and_adds_up_to_the_gps() -> None:
    features = np.zeros(40)
    span = [(features, 0.1 * k, np.array([1.0, 0.05])) for k in range(10)]
    dead_e, dead_n = map(sum, zip(*(_world(h, tuple(b)) for _, h, b in span), strict=True))
    exact = _span_targets(span, dead_e, dead_n)
    assert [t for _, t in exact] == [pytest.approx((1.0, 0.05))] * 10
    off = _span_targets(span, dead_e + 2.0, dead_n - 1.0)
    sums = [sum(_world(h, t)[i] for (_, h, _), (_, t) in zip(span, off, strict=True))
            for i in (0, 1)]
    assert sums == pytest.approx([dead_e + 2.0, dead_n - 1.0])


def test_a_1_hz_drive_gives_about_ten_windows_per_fix() -> None:
    prepared = prepare_drive(synthesize_drive(31, 4.0, "phone"))
    data = collect_windows([prepared])
    used = data.fixes[0].judged
    assert used >= 0.9 * prepared.gps_t_s.size
    assert data.inputs.shape[0] == pytest.approx(10 * used, rel=0.02)


def test_fixes_further_apart_than_a_slow_receiver_give_no_window() -> None:
    drive = synthesize_drive(31, 4.0, "phone")
    keep = np.arange(drive.gps_t_s.size) % 2 == 0  # 2 s apart: more than MAX_SPAN_WINDOWS
    assert MAX_SPAN_WINDOWS * 0.1 < 2.0
    sparse = prepare_drive(dataclasses.replace(drive, gps_t_s=drive.gps_t_s[keep],
                                               lat_deg=drive.lat_deg[keep],
                                               lon_deg=drive.lon_deg[keep]))
    assert collect_windows([sparse]).inputs.shape[0] == 0
