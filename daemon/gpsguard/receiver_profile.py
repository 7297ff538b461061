"""``detector.profile = "auto"``: which bundled profile fits the receiver, from what it sends.

``ProfileChooser`` is fed the GPS epochs as they come and decides once, within the first
``DECIDE_WITHIN_S`` seconds of valid fixes, then keeps its choice. The evidence, in order:

1. the receiver says it has an RTK fix (GGA quality 4 fixed, 5 float) → ``hdd-like``;
2. the receiver gives its own accuracy (GST σ of latitude and longitude) and it is RTK-grade
   (≤ ``RTK_SIGMA_M``) → ``hdd-like``;
3. its rate, once ``RATE_INTERVALS`` intervals are seen: one fix every ``PHONE_INTERVAL_S`` or
   slower (a 1 Hz-class receiver: a phone, a logger's module) → ``phone``. Such a receiver's
   fixes span five or more of the detector's 0.1 s windows and come out of a filter tuned for
   walking and driving at 1 Hz, which lags every manoeuvre by about a fix; its profile is the
   one learnt on that (docs/synthetic-drives.md). A receiver whose GGA says a fix that is not
   RTK is held to ``NON_RTK_S`` first, as in rule 5, so an RTK receiver still converging at
   1 Hz can say so;
4. a GST σ coarser than RTK-grade → ``consumer``;
5. the receiver says its fix is not RTK (GGA quality 1-3, 6) for ``NON_RTK_S`` of valid
   fixes → ``consumer``: what it says of itself is not overruled by a guess from its noise;
6. its rate: slower than ``MIN_NOISE_RATE_HZ`` the fix-to-fix noise cannot be told from the
   car's own motion → ``SLOW_RECEIVER_PROFILE``;
7. a receiver that sends no GGA quality: the noise of its positions. Third differences of
   consecutive, evenly spaced fixes cancel constant velocity and constant acceleration (a jerk
   of 2 m/s³ leaves 2 mm at 10 Hz), so what remains is the receiver's white position noise;
   RTK-grade, alternating in sign as white noise does, on a grid fine enough to show it →
   ``hdd-like``; otherwise → ``consumer``;
8. nothing decided after ``DECIDE_WITHIN_S`` s of valid fixes → ``FALLBACK_PROFILE``.

A wrong ``consumer`` on an RTK receiver costs sensitivity; a wrong ``hdd-like`` on a consumer
receiver costs alarms that never clear: every rule that is unsure says ``consumer``. Likewise
for a slow receiver: ``phone``'s thresholds allow the lagging, wandering error of a 1 Hz
receiver over its horizons, which ``consumer``'s (learnt at 10 Hz) do not, so a good 1 Hz
receiver taken for ``phone`` loses sensitivity, while a phone taken for ``consumer`` raises
alarms that latch (issue 18's drive 2). HDOP decides nothing: it is the satellites'
geometry, the same for a phone and a survey receiver under the same sky, not the receiver's
grade.
The noise test sees white noise only, not an error that wanders over minutes: a consumer
receiver at 5 Hz or more that smooths its positions to centimetres between fixes passes it
(docs/receivers.md), so it is asked only of a receiver that says nothing of its fix.
Pure: epochs in, a ``ProfileChoice`` out; no clock, no I/O.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass

import numpy as np

from gpsguard.core.geo import LocalFrame
from gpsguard.nmea import SECONDS_PER_DAY, GpsEpoch
from gpsguard.quantization import MIN_DISTINCT, position_steps

AUTO_PROFILE = "auto"
"""The ``detector.profile`` value that asks for this chooser."""
RTK_PROFILE = "hdd-like"
FALLBACK_PROFILE = "consumer"
"""What a receiver that shows no RTK-grade evidence is judged with: the noisier profile."""
SLOW_RECEIVER_PROFILE = FALLBACK_PROFILE
"""A receiver slower than ``MIN_NOISE_RATE_HZ`` but faster than a phone's (2-5 Hz)."""
PHONE_PROFILE = "phone"
PHONE_INTERVAL_S = 0.5
"""A median fix interval above this (slower than 2 Hz: 1 Hz receivers, with their receive
jitter and their 1.2 s laggards) is a 1 Hz-class receiver's (rule 3)."""
RTK_QUALITIES = frozenset({4, 5})
"""GGA quality indicators of an RTK fix (4 fixed, 5 float)."""
NON_RTK_S = 5.0
"""Valid fixes spanning this long (s, receiver time) whose GGA says a fix that is not RTK: the
receiver is not RTK-grade (an RTK receiver still converging gets this long to say so)."""
RTK_SIGMA_M = 0.1
"""A receiver noise (σ per axis, m) at or below which it is RTK-grade."""
GST_FIXES = 5
"""Valid fixes with a GST σ whose median decides rule 2."""
RATE_INTERVALS = 5
"""Fix intervals whose median gives the rate (rule 3)."""
MIN_NOISE_RATE_HZ = 5.0
"""Slower than this, a 2 m/s³ jerk moves a fix by jerk·dt³ ≥ 16 mm, and the receiver's
filter spans the car's manoeuvres: the noise test is not made."""
NOISE_DIFFERENCES = 60
"""Third differences the noise test takes its robust spread over."""
EVEN_SPACING_S = 0.002
"""Intervals that differ by less than this are even (NMEA times have 10 ms steps)."""
WHITE_AUTOCORRELATION = -0.4
"""The lag-1 autocorrelation of third differences is -0.75 for white noise; above this,
they are the receiver's filter or the car's motion, not its noise."""
MAX_GRID_M = 0.05
"""Positions on a grid coarser than this (a step, m, ``gpsguard.quantization``) are printed too
coarsely to show RTK-grade noise (4 decimals of a minute: 0.19 m north); so are positions with
too few distinct values to tell a grid (a car standing still on a coarse grid)."""
DECIDE_WITHIN_S = 30.0
"""Valid fixes spanning this long (s, receiver time) without a decision: the fallback."""
THIRD_DIFFERENCE_VARIANCE = 20.0
"""Var(x[k+3] - 3x[k+2] + 3x[k+1] - x[k]) = 20 σ² for white noise of σ."""
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class ProfileChoice:
    """The profile chosen and why, with how much the chooser saw."""

    profile: str
    rule: str
    """Which evidence decided: ``rtk-quality``, ``gst``, ``fix-quality``, ``rate``, ``noise`` or
    ``nothing``."""
    reason: str
    """What was seen, in words (for the log, STATUS-adjacent lines and gps-check)."""
    fixes: int
    """Valid fixes seen when it decided."""
    epochs: int
    """Epochs seen (valid or not)."""

    def as_dict(self) -> dict[str, object]:
        return {"profile": self.profile, "rule": self.rule, "reason": self.reason,
                "fixes": self.fixes, "epochs": self.epochs}


class ProfileChooser:
    """Decides the receiver's profile from its first fixes (see the module docstring)."""

    def __init__(self) -> None:
        self.choice: ProfileChoice | None = None
        self.epochs = 0
        self.fixes = 0
        self._first_utc_s: float | None = None
        self._last_utc_s: float | None = None
        self._intervals: list[float] = []
        self._sigmas_m: list[float] = []
        self._run: deque[tuple[float, float, float]] = deque(maxlen=4)
        """The last fixes of the current evenly spaced run: (utc s, east m, north m)."""
        self._differences: list[tuple[float, float]] = []
        self._lat_deg: list[float] = []
        self._lon_deg: list[float] = []
        self._frame: LocalFrame | None = None
        self._span_s = 0.0
        self._non_rtk_from_s: float | None = None
        """Receiver time of the first fix whose GGA said a fix that is not RTK ..."""
        self._non_rtk_quality: int | None = None
        """... and the quality it said."""

    def observe(self, epoch: GpsEpoch) -> ProfileChoice | None:
        """Take one epoch; the choice once made (the same one from then on), else None."""
        if self.choice is not None:
            return self.choice
        self.epochs += 1
        if not epoch.has_position or epoch.lat_deg is None or epoch.lon_deg is None:
            return None
        self.fixes += 1
        self._note_fix(epoch, epoch.lat_deg, epoch.lon_deg)
        self.choice = self._decide(epoch)
        return self.choice

    def finish(self) -> ProfileChoice:
        """The choice, or for a source that ended before one: the fallback, saying so."""
        if self.choice is not None:
            return self.choice
        return self._chosen(FALLBACK_PROFILE, "nothing",
                            f"undecided after {self.fixes} valid fixes ({self._span_s:.1f} s): "
                            "no RTK evidence")

    def _note_fix(self, epoch: GpsEpoch, lat_deg: float, lon_deg: float) -> None:
        utc_s = epoch.utc_time_s
        if self._first_utc_s is None:
            self._first_utc_s = utc_s
        self._span_s = (utc_s - self._first_utc_s) % SECONDS_PER_DAY
        if self._last_utc_s is not None:
            interval = (utc_s - self._last_utc_s) % SECONDS_PER_DAY
            if interval > 0.0:
                self._intervals.append(interval)
            if self._run and not _even(interval, self._run):
                self._run.clear()
        self._last_utc_s = utc_s
        if epoch.fix_quality is not None and epoch.fix_quality not in RTK_QUALITIES \
                and self._non_rtk_from_s is None:
            self._non_rtk_from_s, self._non_rtk_quality = utc_s, epoch.fix_quality
        sigma = _gst_sigma_m(epoch)
        if sigma is not None:
            self._sigmas_m.append(sigma)
        if self._frame is None:
            self._frame = LocalFrame(lat_deg, lon_deg)
        east, north = self._frame.point_to_east_north(lat_deg, lon_deg)
        self._run.append((utc_s, east, north))
        self._lat_deg.append(lat_deg)
        self._lon_deg.append(lon_deg)
        if len(self._run) == 4:
            x = list(self._run)
            self._differences.append(tuple(  # type: ignore[arg-type]
                x[3][i] - 3.0 * x[2][i] + 3.0 * x[1][i] - x[0][i] for i in (1, 2)))

    def _decide(self, epoch: GpsEpoch) -> ProfileChoice | None:
        if epoch.fix_quality in RTK_QUALITIES:
            return self._chosen(RTK_PROFILE, "rtk-quality",
                                f"GGA fix quality {epoch.fix_quality} (RTK "
                                f"{'fixed' if epoch.fix_quality == 4 else 'float'})")
        sigma = statistics.median(self._sigmas_m) if len(self._sigmas_m) >= GST_FIXES else None
        gst = None if sigma is None else f"GST σ {sigma:.3f} m (median of {len(self._sigmas_m)})"
        if sigma is not None and sigma <= RTK_SIGMA_M:
            return self._chosen(RTK_PROFILE, "gst", f"{gst}: RTK-grade (≤ {RTK_SIGMA_M:g} m)")
        told_s = None if self._non_rtk_from_s is None else \
            (epoch.utc_time_s - self._non_rtk_from_s) % SECONDS_PER_DAY
        if told_s is not None and told_s < NON_RTK_S:
            return None  # waiting for the receiver to say RTK, or for NON_RTK_S
        interval_s = statistics.median(self._intervals) \
            if len(self._intervals) >= RATE_INTERVALS else None
        if interval_s is not None and interval_s > PHONE_INTERVAL_S + EVEN_SPACING_S:
            said = "no GGA fix quality" if told_s is None else \
                f"GGA fix quality {self._non_rtk_quality} (no RTK fix)"
            return self._chosen(PHONE_PROFILE, "rate",
                                f"{1.0 / interval_s:.3g} Hz fixes, {said}: a 1 Hz-class "
                                f"receiver (slower than {1.0 / PHONE_INTERVAL_S:g} Hz)")
        if (gst is not None or told_s is not None) and interval_s is None:
            return self._nothing_after_bound()  # its rate decides between phone and consumer
        if gst is not None:
            return self._chosen(FALLBACK_PROFILE, "gst", f"{gst}: coarser than RTK "
                                f"(≤ {RTK_SIGMA_M:g} m)")
        if told_s is not None:
            return self._chosen(FALLBACK_PROFILE, "fix-quality",
                                f"GGA fix quality {self._non_rtk_quality} for {told_s:.1f} s: "
                                "the receiver has no RTK fix")
        if interval_s is not None and interval_s > 1.0 / MIN_NOISE_RATE_HZ + EVEN_SPACING_S:
            return self._chosen(SLOW_RECEIVER_PROFILE, "rate",
                                f"{1.0 / interval_s:.3g} Hz fixes, no RTK fix quality: "
                                f"slower than {MIN_NOISE_RATE_HZ:g} Hz")
        if len(self._differences) >= NOISE_DIFFERENCES:
            return self._noise_choice()
        return self._nothing_after_bound()

    def _nothing_after_bound(self) -> ProfileChoice | None:
        if self._span_s >= DECIDE_WITHIN_S:
            return self._chosen(FALLBACK_PROFILE, "nothing",
                                f"{self.fixes} valid fixes over {self._span_s:.1f} s without "
                                "RTK evidence")
        return None

    def _noise_choice(self) -> ProfileChoice:
        d = np.asarray(self._differences, dtype=np.float64)
        sigma_m = max(_robust_sigma(d[:, 0]), _robust_sigma(d[:, 1])) \
            / math.sqrt(THIRD_DIFFERENCE_VARIANCE)
        autocorrelation = max(_lag1(d[:, 0]), _lag1(d[:, 1]))
        step_m = _grid_m(self._lat_deg, self._lon_deg)
        seen = (f"position noise {sigma_m:.3f} m from {d.shape[0]} third differences, their "
                f"lag-1 autocorrelation {autocorrelation:.2f}")
        if step_m > MAX_GRID_M:
            grid = "too few distinct positions" if math.isinf(step_m) else \
                f"positions in steps of {step_m:.3f} m"
            return self._chosen(FALLBACK_PROFILE, "noise", f"{seen}; {grid} hide RTK-grade noise")
        if sigma_m > RTK_SIGMA_M:
            return self._chosen(FALLBACK_PROFILE, "noise", f"{seen}: above {RTK_SIGMA_M:g} m")
        if autocorrelation > WHITE_AUTOCORRELATION:
            return self._chosen(FALLBACK_PROFILE, "noise",
                                f"{seen}: smoothed, not white noise (white: -0.75)")
        return self._chosen(RTK_PROFILE, "noise", f"{seen}: RTK-grade white noise "
                            f"(≤ {RTK_SIGMA_M:g} m)")

    def _chosen(self, profile: str, rule: str, reason: str) -> ProfileChoice:
        return ProfileChoice(profile, rule, reason, self.fixes, self.epochs)


def choose_profile(epochs: list[GpsEpoch]) -> ProfileChoice:
    """What ``auto`` picks for a recorded stream of epochs (``gps-check``)."""
    chooser = ProfileChooser()
    for epoch in epochs:
        if chooser.observe(epoch) is not None:
            break
    return chooser.finish()


def _gst_sigma_m(epoch: GpsEpoch) -> float | None:
    sigmas = [s for s in (epoch.lat_sigma_m, epoch.lon_sigma_m) if s is not None]
    return max(sigmas) if sigmas else None


def _even(interval_s: float, run: deque[tuple[float, float, float]]) -> bool:
    if len(run) < 2:
        return True
    return abs(interval_s - (run[-1][0] - run[-2][0]) % SECONDS_PER_DAY) < EVEN_SPACING_S


def _robust_sigma(values: np.ndarray) -> float:
    return float(MAD_TO_SIGMA * np.median(np.abs(values - np.median(values))))


def _grid_m(lat_deg: list[float], lon_deg: list[float]) -> float:
    """The coarser axis's grid step (m); 0 on no grid (finer than ``quantization`` tells);
    infinite when an axis has too few distinct values to tell its grid."""
    steps = position_steps(lat_deg, lon_deg)
    if min(steps.distinct) < MIN_DISTINCT:
        return math.inf
    return max((s for s in (steps.north_m, steps.east_m) if s is not None), default=0.0)


def _lag1(values: np.ndarray) -> float:
    centred = values - values.mean()
    power = float(np.dot(centred, centred))
    return float(np.dot(centred[1:], centred[:-1]) / power) if power > 0.0 else 0.0
