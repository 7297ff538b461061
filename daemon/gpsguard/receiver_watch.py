"""Is the receiver noisier than its profile? Watched while the car stands, reported, never alarmed.

While the car's own speed sensor says it stands, the GPS displacement between two consecutive
fixes is nothing but the receiver's error, differenced. The profile's calibration measured the
same quantity on its drives (``Calibration.reference_noise_m``: the per-axis σ of that
displacement), or found it below what a cm-level receiver may have (``reference_noise_m`` 0:
σ at most ``CM_LEVEL_SIGMA_M``, the bound ``calibrate`` decides "cm-level" by). A receiver that
shows more than ``NOISY_RATIO`` times that σ is noisier than its profile: every threshold was set
for the profile's noise, so false alarms are to be expected, and the fix is a profile or a
calibration that fits the receiver — something to tell the user (a warning in the log, a flag in
STATUS), not a spoofing alarm. It is reported clear again below ``CLEAR_RATIO`` (hysteresis: a
borderline receiver does not flap).

The σ is robust, the median absolute deviation of each axis's displacements from their median
/ 0.6745: a multipath jump at a standstill is one large displacement among many, not more noise
(it makes the watch slower to warn than the calibration's plain σ, never quicker); and a GPS
that moves steadily while the car stands (a spoofer's "stop" attack, an alarm of its own) shifts
the median, not the spread around it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from gpsguard.core.reference import ReferenceConfig

BASELINE_BIAS = 1e-3
"""The references learn from GPS displacements long enough that the noise makes their length
too long by at most this fraction (about σ_d²/L²); ``calibrate`` uses it to set
``Calibration.reference_baseline_m`` and to call a receiver cm-level."""
CM_LEVEL_SIGMA_M = ReferenceConfig().init_baseline_m * math.sqrt(BASELINE_BIAS)
"""The largest per-axis σ of a standstill displacement that ``calibrate`` calls cm-level
(``reference_noise_m`` 0): its baseline σ/√BASELINE_BIAS within the heading's own 5 m."""
NOISY_RATIO = 2.0
"""Noisier than the profile: σ above this × the profile's (4× its variance)."""
CLEAR_RATIO = 1.5
MIN_PAIRS = 30
"""Standstill displacements needed before the watch says anything (60 axis values: the σ's
own sampling spread is then under 10 %, far inside the ratio)."""
WINDOW_PAIRS = 120
"""The watch judges the last this many standstill displacements."""
MAX_INTERVAL_S = 1.5
"""Two fixes further apart than this are not consecutive (a gap): their displacement includes
the receiver's slow wander, which the profile's σ does not."""
MAD_TO_SIGMA = 0.6745


@dataclass(frozen=True)
class NoiseReport:
    """The watch's finding when it changes: noisy or not, and the figures behind it."""

    noisy: bool
    sigma_m: float
    """The receiver's per-axis σ of a standstill displacement, over ``pairs``."""
    expected_m: float
    """The profile's σ of the same (``expected_sigma_m``)."""
    pairs: int

    @property
    def text(self) -> str:
        ratio = self.sigma_m / self.expected_m
        return (f"standstill noise {self.sigma_m:.3f} m per axis between fixes over {self.pairs} "
                f"fix pairs, {ratio:.1f} x the profile's {self.expected_m:.3f} m")


def expected_sigma_m(reference_noise_m: float) -> float:
    """The profile's per-axis σ of a standstill displacement between consecutive fixes, from
    its calibration's ``reference_noise_m`` (0: a cm-level receiver, at most ``CM_LEVEL_SIGMA_M``)."""
    return reference_noise_m if reference_noise_m > 0.0 else CM_LEVEL_SIGMA_M


class NoiseWatch:
    """The module docstring's watch, fed every judged fix."""

    def __init__(self, expected_m: float) -> None:
        if not expected_m > 0.0:
            raise ValueError(f"the expected noise must be positive, got {expected_m!r}")
        self.expected_m = expected_m
        self.noisy = False
        self.last: NoiseReport | None = None
        """The latest figures (None until ``MIN_PAIRS`` standstill displacements were seen)."""
        self._values: deque[tuple[float, float]] = deque(maxlen=WINDOW_PAIRS)
        self._t_s: float | None = None

    def observe(self, t_s: float, displacement_en: tuple[float, float], standstill: bool
                ) -> NoiseReport | None:
        """One judged fix: its GPS displacement since the previous fix and whether the car
        stood over it. Returns a report when the finding changes (noisy, or clear again)."""
        previous, self._t_s = self._t_s, t_s
        if not standstill or previous is None or not 0.0 < t_s - previous <= MAX_INTERVAL_S:
            return None
        if not all(math.isfinite(v) for v in displacement_en):
            return None
        self._values.append(displacement_en)
        pairs = len(self._values)
        if pairs < MIN_PAIRS:
            return None
        d = np.array(self._values)
        sigma = float(np.median(np.abs(d - np.median(d, axis=0)))) / MAD_TO_SIGMA
        self.last = NoiseReport(self.noisy, sigma, self.expected_m, pairs)
        ratio = sigma / self.expected_m
        if ratio > NOISY_RATIO and not self.noisy or ratio < CLEAR_RATIO and self.noisy:
            self.noisy = not self.noisy
            self.last = NoiseReport(self.noisy, sigma, self.expected_m, pairs)
            return self.last
        return None

    def forget(self) -> None:
        """A new receiver profile or a GPS restart: the displacements so far say nothing."""
        self._values.clear()
        self._t_s = None
        self.noisy = False
        self.last = None
