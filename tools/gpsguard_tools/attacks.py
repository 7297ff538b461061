"""GPS spoofing attacks: the paper's four, drawn at random (seeded) from documented ranges.

An attack only touches the GPS stream: it returns an offset (east, north, metres) for each
fix, to add to the clean position. Ranges (docs/attacks.md):

- turn-by-turn: vehicle moving ≥ 5 m/s; the spoofed track turns away by 30–90° (either
  side), reached along a smooth ramp of 1–3 s, and follows the deviated route for 5–30 s;
  then the receiver re-locks on the real signals and the position snaps back.
- stop: vehicle standing still; the spoofed GPS drives off along the last heading, its
  speed ramping smoothly (cosine ramp, peak acceleration 1–3 m/s²) to 3–15 m/s; 5–30 s
  in all, inside the standstill.
- overshoot: vehicle moving ≥ 5 m/s; the spoofed GPS slows smoothly to 0 in 1–3 s and is
  held for 5–30 s; then snaps back.
- small-bias: x and y each shifted by 1 m per GPS epoch (signs drawn) for 101 epochs,
  then the offset is held to the end of the drive. ``small-bias-scaled`` steps
  0.79 × the static displacement threshold per epoch instead (the paper's 1.41/1.79).
- slow-drift: beyond the paper. The position drifts at a constant 0.1–1 m/s in a random
  direction (uniform in 0–360°) for 60–300 s, then the offset is held to the end of the
  drive. ``magnitude`` is the rate (m/s).
- stealthy-drift: a drift that keeps every per-epoch displacement error just under the
  adaptive detector's ε: it moves ``STEALTH_FRACTION`` × ε per GPS epoch, with ε the
  calibration's ε0 = k·σ0 (what a spoofer who knew the detector would aim under; ε moves
  very little from ε0 because n0 is large). Random direction, 60–300 s, then held.

Onsets fall at least 60 s after the start and the attack ends at least 5 s before the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

ATTACK_KINDS = ("turn-by-turn", "stop", "overshoot", "small-bias", "small-bias-scaled",
                "slow-drift", "stealthy-drift")
PAPER_ATTACKS = ("turn-by-turn", "stop", "overshoot", "small-bias")
DRIFT_ATTACKS = ("slow-drift", "stealthy-drift")
DRIFT_RATE_MPS = (0.1, 1.0)
DRIFT_DURATION_S = (60.0, 300.0)
STEALTH_FRACTION = 0.9
"""stealthy-drift's step per GPS epoch as a fraction of the calibration's ε0."""
MIN_MOVING_MPS = 5.0
SMALL_BIAS_STEPS = 101
LEAD_IN_S = 60.0
LEAD_OUT_S = 5.0
LABEL_TOLERANCE_M = 1e-4
"""Displacements that differ by more than this count as attacked. 0.1 mm is rounding only:
unix timestamps (~1.5e9 s) carry ~0.2 µs of float resolution, which at a small-bias ramp's
14 m/s moves a fix by a few µm."""


@dataclass(frozen=True)
class AttackSpec:
    """One drawn attack instance. Times are absolute (the drive's unix seconds)."""

    kind: str
    onset_s: float
    ramp_s: float
    hold_s: float
    magnitude: float
    """turn-by-turn: deviation (deg, signed, + = left); stop: target speed (m/s);
    overshoot: unused (0); small-bias: step per axis (m); slow-drift: rate (m/s);
    stealthy-drift: step per GPS epoch (m)."""
    direction_rad: float = 0.0
    """stop: heading of the fake drive-off (CCW from east); small-bias, drifts: direction."""
    epoch_s: float = 0.1

    @property
    def end_s(self) -> float:
        """Time the spoofed displacement stops differing (small-bias: the last step)."""
        if self.kind in DRIFT_ATTACKS:
            return self.onset_s + self.hold_s
        if self.kind.startswith("small-bias"):
            return self.onset_s + SMALL_BIAS_STEPS * self.epoch_s
        return self.onset_s + self.ramp_s + self.hold_s


    @property
    def drift_mps(self) -> float:
        """A drift's rate (m/s); 0 for the other attacks."""
        if self.kind == "slow-drift":
            return self.magnitude
        if self.kind == "stealthy-drift":
            return self.magnitude / self.epoch_s
        return 0.0


@dataclass(frozen=True)
class Track:
    """What attack planning needs to know about the true motion, per 0.1 s epoch."""

    epoch_t_s: F64
    speed_mps: F64
    """Speedometer speed per epoch (NaN where unknown); 0 = standing still."""
    course_rad: F64
    """Course over ground of the clean GPS per epoch (CCW from east), held when stopped."""
    epoch_s: float



def draw_attack(kind: str, track: Track, rng: np.random.Generator,
                scaled_step_m: float | None = None, epsilon_m: float | None = None,
                drift_mps: float | None = None) -> AttackSpec | None:
    """Draw one instance of ``kind``; None when the drive has no eligible onset.

    ``scaled_step_m`` is small-bias-scaled's step, ``epsilon_m`` the calibration's ε0 for
    stealthy-drift; ``drift_mps`` fixes slow-drift's rate instead of drawing it.
    """
    if kind in DRIFT_ATTACKS:
        return _draw_drift(kind, track, rng, epsilon_m, drift_mps)
    if kind == "turn-by-turn":
        ramp, hold = rng.uniform(1.0, 3.0), rng.uniform(5.0, 30.0)
        deviation = rng.uniform(30.0, 90.0) * rng.choice([-1.0, 1.0])
        onset = _moving_onset(track, ramp, ramp + hold, rng)
        return None if onset is None else AttackSpec(kind, onset, ramp, hold, deviation,
                                                     epoch_s=track.epoch_s)
    if kind == "overshoot":
        ramp, hold = rng.uniform(1.0, 3.0), rng.uniform(5.0, 30.0)
        onset = _moving_onset(track, ramp, ramp + hold, rng)
        return None if onset is None else AttackSpec(kind, onset, ramp, hold, 0.0,
                                                     epoch_s=track.epoch_s)
    if kind == "stop":
        return _draw_stop(track, rng)
    if kind in ("small-bias", "small-bias-scaled"):
        if kind == "small-bias-scaled":
            if scaled_step_m is None:
                raise ValueError("small-bias-scaled needs the scaled step (0.79 × threshold)")
            per_axis = scaled_step_m / math.sqrt(2.0)
        else:
            per_axis = 1.0
        quadrant = rng.integers(0, 4)
        direction = math.pi / 4 + quadrant * math.pi / 2
        span = SMALL_BIAS_STEPS * track.epoch_s
        onset = _any_onset(track, span, rng)
        return None if onset is None else AttackSpec(kind, onset, 0.0, 0.0, per_axis,
                                                     direction, track.epoch_s)
    raise ValueError(f"unknown attack {kind!r}; known: {', '.join(ATTACK_KINDS)}")


def offsets(spec: AttackSpec, t_s: F64, east_m: F64, north_m: F64,
            still: NDArray[np.bool_] | None = None) -> tuple[F64, F64]:
    """Offset (east, north) to add to each clean fix (times ``t_s``) to spoof it.

    Turn-by-turn and overshoot reshape the vehicle's motion, not the receiver's noise: they
    work on the track smoothed over 0.5 s, with no motion where ``still`` (the speedometer
    reads 0) — so a standing car's spoofed fixes carry the same noise as its true ones.
    """
    if spec.kind in ("turn-by-turn", "overshoot"):
        se, sn = _motion_track(t_s, east_m, north_m, still)
        if spec.kind == "turn-by-turn":
            return _turn_offsets(spec, t_s, se, sn)
        return _overshoot_offsets(spec, t_s, se, sn)
    if spec.kind == "stop":
        return _stop_offsets(spec, t_s)
    if spec.kind in DRIFT_ATTACKS:
        distance = spec.drift_mps * np.clip(t_s - spec.onset_s, 0.0, spec.hold_s)
        return (distance * math.cos(spec.direction_rad),
                distance * math.sin(spec.direction_rad))
    steps = np.clip((t_s - spec.onset_s) / spec.epoch_s, 0.0, SMALL_BIAS_STEPS)
    step = spec.magnitude * math.sqrt(2.0)
    return (steps * step * math.cos(spec.direction_rad),
            steps * step * math.sin(spec.direction_rad))


def _draw_drift(kind: str, track: Track, rng: np.random.Generator, epsilon_m: float | None,
                drift_mps: float | None) -> AttackSpec | None:
    rate = rng.uniform(*DRIFT_RATE_MPS)
    duration = rng.uniform(*DRIFT_DURATION_S)
    direction = rng.uniform(0.0, math.tau)
    if kind == "slow-drift":
        magnitude = rate if drift_mps is None else drift_mps
        if magnitude <= 0:
            raise ValueError(f"slow-drift: the rate must be positive, got {magnitude} m/s")
    else:
        if epsilon_m is None or epsilon_m <= 0:
            raise ValueError("stealthy-drift needs the calibration's epsilon (k × sigma0)")
        magnitude = STEALTH_FRACTION * epsilon_m
    onset = _any_onset(track, duration, rng)
    return None if onset is None else AttackSpec(kind, onset, 0.0, duration, magnitude,
                                                 direction, track.epoch_s)


def _smoothstep(x: F64) -> F64:
    x = np.clip(x, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def _motion_track(t_s: F64, east_m: F64, north_m: F64,
                  still: NDArray[np.bool_] | None) -> tuple[F64, F64]:
    period = float(np.median(np.diff(t_s))) if t_s.size > 1 else 1.0
    half = max(0, int(round(0.25 / period)))
    if half:
        kernel = np.ones(2 * half + 1) / (2 * half + 1)
        east_m = np.convolve(np.pad(east_m, half, mode="edge"), kernel, mode="valid")
        north_m = np.convolve(np.pad(north_m, half, mode="edge"), kernel, mode="valid")
    if still is not None:
        de, dn = _increments(east_m, north_m)
        east_m = np.cumsum(np.where(still, 0.0, de)) + east_m[0]
        north_m = np.cumsum(np.where(still, 0.0, dn)) + north_m[0]
    return east_m, north_m


def still_at(track: Track, t_s: F64) -> NDArray[np.bool_]:
    """Per fix time: does the speedometer read 0 in the epoch that contains it?"""
    k = np.clip(np.searchsorted(track.epoch_t_s, t_s - 1e-9), 0, track.epoch_t_s.size - 1)
    return np.nan_to_num(track.speed_mps[k], nan=1.0) <= 0.0


def _increments(east_m: F64, north_m: F64) -> tuple[F64, F64]:
    return np.diff(east_m, prepend=east_m[0]), np.diff(north_m, prepend=north_m[0])


def _active(spec: AttackSpec, t_s: F64) -> NDArray[np.bool_]:
    return (t_s > spec.onset_s) & (t_s <= spec.end_s)


def _turn_offsets(spec: AttackSpec, t_s: F64, east_m: F64, north_m: F64) -> tuple[F64, F64]:
    de, dn = _increments(east_m, north_m)
    delta = np.radians(spec.magnitude) * _smoothstep((t_s - spec.onset_s) / spec.ramp_s)
    active = _active(spec, t_s)
    c, s = np.cos(delta) - 1.0, np.sin(delta)
    oe = np.cumsum(np.where(active, c * de - s * dn, 0.0))
    on = np.cumsum(np.where(active, s * de + c * dn, 0.0))
    return np.where(active, oe, 0.0), np.where(active, on, 0.0)


def _overshoot_offsets(spec: AttackSpec, t_s: F64, east_m: F64,
                       north_m: F64) -> tuple[F64, F64]:
    de, dn = _increments(east_m, north_m)
    kept = 1.0 - _smoothstep((t_s - spec.onset_s) / spec.ramp_s)
    active = _active(spec, t_s)
    oe = np.cumsum(np.where(active, (kept - 1.0) * de, 0.0))
    on = np.cumsum(np.where(active, (kept - 1.0) * dn, 0.0))
    return np.where(active, oe, 0.0), np.where(active, on, 0.0)


def _stop_offsets(spec: AttackSpec, t_s: F64) -> tuple[F64, F64]:
    tau = np.clip(t_s - spec.onset_s, 0.0, None)
    ramp, v = spec.ramp_s, spec.magnitude
    in_ramp = v * (tau / 2.0 - ramp / (2.0 * np.pi) * np.sin(np.pi * np.minimum(tau, ramp) / ramp))
    distance = np.where(tau <= ramp, in_ramp, v * (ramp / 2.0 + (tau - ramp)))
    distance = np.where(_active(spec, t_s), distance, 0.0)
    return distance * math.cos(spec.direction_rad), distance * math.sin(spec.direction_rad)


def _window_ok(track: Track, total_s: float) -> NDArray[np.bool_]:
    t = track.epoch_t_s
    return (t >= t[0] + LEAD_IN_S) & (t + total_s <= t[-1] - LEAD_OUT_S)


def _moving_onset(track: Track, ramp_s: float, total_s: float,
                  rng: np.random.Generator) -> float | None:
    n_ramp = max(1, int(math.ceil(ramp_s / track.epoch_s)))
    fast = np.nan_to_num(track.speed_mps, nan=0.0) >= MIN_MOVING_MPS
    # an onset is eligible when the vehicle stays fast through the whole ramp
    run = np.convolve(fast.astype(int), np.ones(n_ramp, dtype=int), mode="full")[n_ramp - 1:]
    ok = (run[: fast.size] == n_ramp) & _window_ok(track, total_s)
    return _pick(track, ok, rng)


def _any_onset(track: Track, total_s: float, rng: np.random.Generator) -> float | None:
    known = np.isfinite(track.speed_mps)
    return _pick(track, known & _window_ok(track, total_s), rng)


def _pick(track: Track, ok: NDArray[np.bool_], rng: np.random.Generator) -> float | None:
    candidates = np.flatnonzero(ok)
    if candidates.size == 0:
        return None
    return float(track.epoch_t_s[candidates[rng.integers(0, candidates.size)]])


def _draw_stop(track: Track, rng: np.random.Generator) -> AttackSpec | None:
    target, accel = rng.uniform(3.0, 15.0), rng.uniform(1.0, 3.0)
    ramp = math.pi * target / (2.0 * accel)
    total = max(rng.uniform(5.0, 30.0), ramp + 1.0)
    stops = _standstills(track)
    fits = [(a, b) for a, b in stops if b - a >= total + 1.0]
    if not fits:
        longest = max((b - a for a, b in stops), default=0.0)
        total = longest - 1.0
        if total < max(5.0, ramp + 1.0):
            return None
        fits = [(a, b) for a, b in stops if b - a >= total + 1.0]
    start, end = fits[rng.integers(0, len(fits))]
    onset = start + 0.5 + rng.uniform(0.0, max(0.0, end - start - total - 1.0))
    k = int(np.searchsorted(track.epoch_t_s, start))
    heading = float(track.course_rad[max(0, k - 1)])
    return AttackSpec("stop", onset, ramp, total - ramp, target, heading, track.epoch_s)


def _standstills(track: Track) -> list[tuple[float, float]]:
    """(start, end) of runs where the speedometer reads 0, inside the lead-in/out margins."""
    still = np.nan_to_num(track.speed_mps, nan=1.0) <= 0.0
    t = track.epoch_t_s
    lo, hi = t[0] + LEAD_IN_S, t[-1] - LEAD_OUT_S
    edges = np.flatnonzero(np.diff(np.concatenate(([0], still.astype(int), [0]))))
    runs = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        start, end = max(float(t[a]), lo), min(float(t[b - 1]), hi)
        if end > start:
            runs.append((start, end))
    return runs


@dataclass(frozen=True)
class EpochLabels:
    """Ground truth per epoch, for the epochs that have a GPS fix."""

    attacked: NDArray[np.bool_]
    """The paper's label: the spoofed displacement since the previous fix differs."""
    offset: NDArray[np.bool_]
    """The second label: the spoofed position differs from the true one."""


def epoch_labels(clean_en: F64, spoofed_en: F64, has_fix: NDArray[np.bool_]) -> EpochLabels:
    """Labels from the clean and spoofed (n_epochs, 2) epoch positions (NaN-free where fixed)."""
    diff = np.where(has_fix[:, None], spoofed_en - clean_en, 0.0)
    offset = has_fix & (np.hypot(diff[:, 0], diff[:, 1]) > LABEL_TOLERANCE_M)
    attacked = np.zeros(has_fix.size, dtype=bool)
    idx = np.flatnonzero(has_fix)
    step = np.diff(diff[idx], axis=0)
    attacked[idx[1:]] = np.hypot(step[:, 0], step[:, 1]) > LABEL_TOLERANCE_M
    return EpochLabels(attacked, offset)
