"""Calibration of the multi-horizon consistency check from clean drives.

An observing monitor (it never flags, so it trusts every fix) runs the consistency check
with a unit error model and no thresholds, and keeps for every horizon and fix the residual
r between GPS and dead-reckoning, the distance d and the bias lever L since the anchor.

- The error model σ² = 2·σ_gps² + 2·σ_m²·(1 − exp(−a/τ)) + (σ_d·d)² + (σ_b·L)² is a
  non-negative least-squares fit of r² on (1, 1 − exp(−a/τ), d², L²) over all horizons
  (a the age of the fix compared with; σ_gps from the standstill noise when the fit
  leaves it below that), for each τ of ``MARKOV_TAUS_S``, keeping the τ that fits best;
  then scaled so that the 95th percentile of r/σ is 1. The σ_m term is a receiver whose
  error wanders over tens of seconds (a consumer receiver's Gauss–Markov error): without
  it σ_gps has to cover the 60 s difference and the 10 s horizon goes blind. When the
  fit leaves σ_m at 0 the file has no such keys.
- Per horizon: z_threshold = margin × the largest clean z, with the leave-one-session-out
  margin of the static thresholds (``loso_margin``) but at least ``MIN_Z_MARGIN`` (1.5);
  the CUSUM's slack k is ``CUSUM_SLACK`` (0.9) × that threshold (a lower slack integrates
  the slow reference's sustained lag in long curves and at highway speed into false alarms:
  on the real RAV4 capture z sits near 0.86 of a tighter threshold for tens of seconds), and
  its decision level h = ``CUSUM_MARGIN`` (3) × the largest clean CUSUM, at least
  ``MIN_CUSUM_LEVEL`` (30). For a metre-level receiver the slack is the clean z's
  ``RECEIVER_SLACK_PERCENTILE`` (99th) percentile instead, and comparisons across a GPS
  gap get their own σ factor (``gap_factor``). A fixed margin, not the leave-one-out one: the CUSUM maxima of
  clean sessions scatter far more than their z maxima.
- The latched track (dead-reckoning with the learning reference) error per metre, from
  windows of ``TRACK_WINDOWS_S`` over the clean drives: the 95th percentile of r/d.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.consistency import ConsistencyCalibration, ErrorModel, HorizonLimits

HORIZONS_S = (10.0, 60.0)
MARKOV_TAUS_S = (15.0, 30.0, 60.0, 120.0, 240.0)
"""Correlation times tried for the receiver's wandering error (the best fit is kept)."""
TRACK_WINDOWS_S = (60.0, 300.0, 600.0)
MIN_TRACK_DISTANCE_M = 100.0
MIN_Z_MARGIN = 1.5
"""The z thresholds' margin is at least this: clean drives outside the calibration set
(and the real RAV4 capture) reach 1.2-1.3 × the calibration sessions' largest z."""
MIN_CUSUM_LEVEL = 30.0
CUSUM_SLACK = 0.9
"""The CUSUM's slack as a fraction of the z threshold."""
CUSUM_MARGIN = 3.0
RECEIVER_SLACK_PERCENTILE = 99.0
"""For a metre-level receiver (whose error model has the wandering term) the CUSUM's slack
is this percentile of the clean z instead: with slack at 0.9 × a z threshold of about 3
the CUSUM only ever saw what the z test sees, and a 0.5 m/s drift (z 1.5-2.5 for tens of
seconds against the consumer model) never summed up."""
UNIT_MODEL = ErrorModel(1.0, 0.0, 0.0, 0.0)


def observing_calibration() -> ConsistencyCalibration:
    """Unit σ and no thresholds: the check only measures."""
    inf = math.inf
    return ConsistencyCalibration(UNIT_MODEL, tuple(HorizonLimits(h, inf, inf, inf)
                                                    for h in HORIZONS_S))


@dataclass
class ConsistencySamples:
    """One clean drive's residuals per horizon, and its track displacements."""

    session: str
    horizon_s: NDArray[np.float64]
    residual_m: NDArray[np.float64]
    distance_m: NDArray[np.float64]
    lever_m_s: NDArray[np.float64]
    t_s: NDArray[np.float64]
    gps_en: NDArray[np.float64]
    """(n, 2) GPS displacement per judged fix."""
    pred_en: NDArray[np.float64]
    """(n, 2) the reference's predicted displacement per judged fix."""
    age_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """Per horizon sample: the age of the fix compared with (s); empty = the horizon."""

    across_gap: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """Per horizon sample: the fix compared with is from before a GPS gap; empty = none."""

    def ages(self) -> NDArray[np.float64]:
        return self.age_s if self.age_s.size == self.horizon_s.size else self.horizon_s

    def gaps(self) -> NDArray[np.bool_]:
        if self.across_gap.size == self.horizon_s.size:
            return self.across_gap
        return np.zeros(self.horizon_s.size, dtype=bool)

    def regular(self) -> ConsistencySamples:
        """These samples without the comparisons across a GPS gap."""
        keep = ~self.gaps()
        return replace(self, horizon_s=self.horizon_s[keep], residual_m=self.residual_m[keep],
                       distance_m=self.distance_m[keep], lever_m_s=self.lever_m_s[keep],
                       age_s=self.ages()[keep], across_gap=np.zeros(int(keep.sum()), dtype=bool))


def _nonnegative_fit(a: NDArray[np.float64],
                     b: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """(x, cost) of min |a x − b| with x ≥ 0, by trying every subset of the few columns."""
    best, best_cost = np.zeros(a.shape[1]), float(np.sum(b * b))
    for k in range(1, a.shape[1] + 1):
        for cols in itertools.combinations(range(a.shape[1]), k):
            x, *_ = np.linalg.lstsq(a[:, cols], b, rcond=None)
            if (x < 0).any():
                continue
            full = np.zeros(a.shape[1])
            full[list(cols)] = x
            cost = float(np.sum((a @ full - b) ** 2))
            if cost < best_cost:
                best, best_cost = full, cost
    return best, best_cost


def fit_error_model(samples: Sequence[ConsistencySamples], gps_noise_m: float,
                    markov_taus_s: Sequence[float] = MARKOV_TAUS_S) -> ErrorModel:
    """The error model of the module docstring; ``markov_taus_s`` empty: no wandering
    error term (a cm-level receiver). Comparisons across a GPS gap are left out of the
    fit; they set ``gap_sigma_factor`` (``gap_factor``)."""
    if any(s.gaps().any() for s in samples):
        regular = [s.regular() for s in samples]
        model = fit_error_model(regular, gps_noise_m, markov_taus_s)
        return replace(model, gap_sigma_factor=gap_factor(samples, model))
    r = np.concatenate([s.residual_m for s in samples])
    d = np.concatenate([s.distance_m for s in samples])
    lever = np.concatenate([s.lever_m_s for s in samples])
    if r.size < 10:
        raise ValueError("consistency calibration needs more clean driving (no horizon judged)")
    # each horizon weighs the same: scale rows by the inverse of their typical r²
    hz = np.concatenate([s.horizon_s for s in samples])
    weight = np.ones(r.size)
    for h in np.unique(hz):
        sel = hz == h
        weight[sel] = 1.0 / max(float(np.mean(r[sel] ** 2)), 1e-12)
    w = np.sqrt(weight)
    age = np.concatenate([s.ages() for s in samples])
    columns = [np.full(r.size, 2.0), d ** 2, lever ** 2]
    # (cost, τ, [σ_gps², σ_m², σ_d², σ_b²]) per τ tried; without τs the old three columns
    fits: list[tuple[float, float, NDArray[np.float64]]] = []
    if not markov_taus_s:
        c, cost = _nonnegative_fit(np.stack(columns, axis=1) * w[:, None], r ** 2 * w)
        fits.append((cost, 0.0, np.array([c[0], 0.0, c[1], c[2]])))
    for tau in markov_taus_s:
        a = np.stack([columns[0], -2.0 * np.expm1(-age / tau), *columns[1:]],
                     axis=1) * w[:, None]
        c, cost = _nonnegative_fit(a, r ** 2 * w)
        fits.append((cost, tau, c))
    _, tau, c = min(fits, key=lambda f: f[0])
    g2 = max(float(c[0]), gps_noise_m ** 2)
    markov = math.sqrt(float(c[1]))
    model = ErrorModel(math.sqrt(g2), math.sqrt(float(c[2])), math.sqrt(float(c[3])), 0.0,
                       markov, tau if markov > 0 else 0.0)
    z = r / np.array([model.sigma_m(x, y, t) for x, y, t in zip(d, lever, age, strict=True)])
    k = float(np.percentile(z, 95))
    return ErrorModel(model.gps_noise_m * k, model.distance_sigma * k, model.bias_sigma_rps * k,
                      track_distance_sigma(samples), model.markov_sigma_m * k,
                      model.markov_tau_s)


def gap_factor(samples: Sequence[ConsistencySamples], model: ErrorModel) -> float:
    """How many times the regular σ a comparison across a GPS gap needs: the largest clean
    z across a gap over the largest regular one (at least 1), so that a tunnel's dead
    reckoning passes the regular thresholds and CUSUMs as the regular comparisons do."""
    worst = {True: 0.0, False: 0.0}
    for s in samples:
        gaps = s.gaps()
        for x, y, a, r, g in zip(s.distance_m, s.lever_m_s, s.ages(), s.residual_m, gaps,
                                 strict=True):
            worst[bool(g)] = max(worst[bool(g)], float(r) / model.sigma_m(x, y, a))
    return max(1.0, worst[True] / worst[False]) if worst[False] > 0 else 1.0


def track_distance_sigma(samples: Sequence[ConsistencySamples]) -> float:
    """95th percentile of r/d for the learning reference's dead-reckoning over long windows."""
    ratios = []
    for s in samples:
        if s.t_s.size < 2:
            continue
        g = np.cumsum(s.gps_en, axis=0)
        p = np.cumsum(s.pred_en, axis=0)
        dist = np.cumsum(np.hypot(s.pred_en[:, 0], s.pred_en[:, 1]))
        for window in TRACK_WINDOWS_S:
            for start in np.arange(s.t_s[0], s.t_s[-1] - window, window / 4.0):
                i, j = np.searchsorted(s.t_s, [start, start + window])
                j = min(j, s.t_s.size - 1)
                d = dist[j] - dist[i]
                if d < MIN_TRACK_DISTANCE_M:
                    continue
                r = float(np.hypot(*((g[j] - g[i]) - (p[j] - p[i]))))
                ratios.append(r / d)
    return float(np.percentile(ratios, 95)) if ratios else 0.01


def horizon_limits(samples: Sequence[ConsistencySamples], model: ErrorModel,
                   margin_of: Any, slack_percentile: float | None = None
                   ) -> tuple[HorizonLimits, ...]:
    """Every horizon's z threshold, CUSUM slack and level, from the clean z sequences.
    ``slack_percentile``: the slack is that percentile of the clean z (not ``CUSUM_SLACK``
    × the threshold)."""
    limits = []
    for h in HORIZONS_S:
        per_session = []
        for s in samples:
            sel = s.horizon_s == h
            z = s.residual_m[sel] / np.array([
                model.sigma_m(x, y, a) for x, y, a in zip(s.distance_m[sel], s.lever_m_s[sel],
                                                          s.ages()[sel], strict=True)])
            if s.gaps().any():
                z = np.where(s.gaps()[sel], z / model.gap_sigma_factor, z)
            per_session.append(z)
        all_z = np.concatenate(per_session)
        if all_z.size == 0:
            raise ValueError(f"consistency calibration: no fix judged over the {h:g} s horizon")
        z_max = [float(z.max()) for z in per_session if z.size]
        z_threshold = max(MIN_Z_MARGIN, margin_of(z_max)) * max(z_max)
        slack = (CUSUM_SLACK * z_threshold if slack_percentile is None
                 else float(np.percentile(all_z, slack_percentile)))
        s_max = [_cusum_max(z, slack) for z in per_session if z.size]
        level = max(MIN_CUSUM_LEVEL, CUSUM_MARGIN * max(s_max))
        limits.append(HorizonLimits(h, z_threshold, slack, level))
    return tuple(limits)


def _cusum_max(z: NDArray[np.float64], slack: float) -> float:
    s, worst = 0.0, 0.0
    for x in z:
        s = max(0.0, s + float(x) - slack)
        worst = max(worst, s)
    return worst


def consistency_section(cal: ConsistencyCalibration, samples: Sequence[ConsistencySamples]
                        ) -> dict[str, Any]:
    m = cal.model
    return {
        "gps_noise_m": m.gps_noise_m,
        "distance_sigma": m.distance_sigma,
        "bias_sigma_rps": m.bias_sigma_rps,
        "track_distance_sigma": m.track_distance_sigma,
        **({"markov_sigma_m": m.markov_sigma_m, "markov_tau_s": m.markov_tau_s}
           if m.markov_sigma_m > 0 else {}),
        **({"gap_sigma_factor": m.gap_sigma_factor} if m.gap_sigma_factor != 1.0 else {}),
        "horizons": [{"horizon_s": h.horizon_s, "z_threshold": h.z_threshold,
                      "cusum_slack": h.cusum_slack, "cusum_threshold": h.cusum_threshold}
                     for h in cal.horizons],
        "fixes_used": int(sum(s.residual_m.size for s in samples)),
    }
