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
- Per horizon the z threshold, the CUSUM level and the along-track threshold are set for
  a share of the target false-alarm rate from the tail of their clean figures, bounded in
  the number of independent exceedances (``consistency_limits``). The CUSUM's slack k is
  ``CUSUM_SLACK`` (0.9) × the z threshold (a lower slack integrates the slow reference's
  sustained lag in long curves and at highway speed into false alarms: on the real RAV4
  capture z sits near 0.86 of a tighter threshold for tens of seconds), its level at least
  ``MIN_CUSUM_LEVEL`` (30). For a metre-level receiver the slack is the clean z's
  ``RECEIVER_SLACK_PERCENTILE`` (99th) percentile instead, and comparisons across a GPS
  gap get their own σ factor (``gap_factor``).
- The latched track (dead-reckoning with the learning reference) error per metre, from
  windows of ``TRACK_WINDOWS_S`` over the clean drives: the 95th percentile of r/d.
- The along-track check against the odometer (``OdometerModel``): a non-negative
  least-squares fit of the along-track residual a² on (1, 1 − exp(−age/τ), D², D²/D_learnt),
  τ the best fit of ``MARKOV_TAUS_S`` (for a receiver with a wandering error), over all
  horizons' comparisons (not across a gap), scaled so that the 95th percentile of |a|/σ_a
  is 1; ``persist_s`` = the calibration's ``step_revert_s`` (a multipath step lasts no
  longer); the figure its threshold bounds is the clean |a|/σ_a as it lasted ``persist_s``
  (the minimum over every such stretch, ``persistent_along_z``). For a receiver with a
  wandering error each drive's z is first divided by its own level (``AlongLevel``,
  replayed over the session as the check runs it), whose prior is the calibration
  drives' mean z² (each at most 1), written per horizon as ``odometer_mean_z2``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.consistency import (
    AlongLevel,
    ConsistencyCalibration,
    ConsistencyConfig,
    ErrorModel,
    HorizonLimits,
    OdometerModel,
    Persistence,
)
from gpsguard.errors import BadInputError

HORIZONS_S = (10.0, 60.0)
MARKOV_TAUS_S = (15.0, 30.0, 60.0, 120.0, 240.0)
"""Correlation times tried for the receiver's wandering error (the best fit is kept)."""
TRACK_WINDOWS_S = (60.0, 300.0, 600.0)
MIN_TRACK_DISTANCE_M = 100.0
MIN_Z_MARGIN = 1.5
"""Where too few large z were seen to fit a tail, the z threshold is this × the largest:
clean drives outside the calibration set (and the real RAV4 capture) reach 1.2-1.3 × the
calibration sessions' largest z."""
MIN_CUSUM_LEVEL = 30.0
CUSUM_SLACK = 0.9
"""The CUSUM's slack as a fraction of the z threshold."""
CUSUM_MARGIN = 3.0
"""Where too few CUSUM excursions were seen to fit a tail, the level is this × the largest."""
RECEIVER_SLACK_PERCENTILE = 99.0
"""For a metre-level receiver (whose error model has the wandering term) the CUSUM's slack
is this percentile of the clean z instead: with slack at 0.9 × a z threshold of about 3
the CUSUM only ever saw what the z test sees, and a 0.5 m/s drift (z 1.5-2.5 for tens of
seconds against the consumer model) never summed up."""
UNIT_MODEL = ErrorModel(1.0, 0.0, 0.0, 0.0)
UNIT_ODOMETER = OdometerModel(1.0, 0.0, 0.0)


def observing_calibration() -> ConsistencyCalibration:
    """Unit σ and no thresholds: the check only measures."""
    inf = math.inf
    return ConsistencyCalibration(UNIT_MODEL, tuple(HorizonLimits(h, inf, inf, inf)
                                                    for h in HORIZONS_S), UNIT_ODOMETER)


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
    along_residual_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """Per horizon sample: the along-track residual against the odometer (NaN: none)."""
    odometer_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    learnt_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    sample_t_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """Per horizon sample: the time of the fix judged."""

    def along(self) -> NDArray[np.bool_]:
        """Which horizon samples have an along-track comparison."""
        if self.along_residual_m.size != self.horizon_s.size:
            return np.zeros(self.horizon_s.size, dtype=bool)
        return np.isfinite(self.along_residual_m)

    def ages(self) -> NDArray[np.float64]:
        return self.age_s if self.age_s.size == self.horizon_s.size else self.horizon_s

    def gaps(self) -> NDArray[np.bool_]:
        if self.across_gap.size == self.horizon_s.size:
            return self.across_gap
        return np.zeros(self.horizon_s.size, dtype=bool)

    def regular(self) -> ConsistencySamples:
        """These samples' horizon comparisons without those across a GPS gap (for the
        error-model fit; the along-track fields are left out)."""
        keep = ~self.gaps()
        return ConsistencySamples(self.session, self.horizon_s[keep], self.residual_m[keep],
                                  self.distance_m[keep], self.lever_m_s[keep], self.t_s,
                                  self.gps_en, self.pred_en, self.ages()[keep],
                                  np.zeros(int(keep.sum()), dtype=bool))


def _names(samples: Sequence[ConsistencySamples]) -> str:
    return ", ".join(s.session for s in samples)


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
        raise BadInputError(f"{_names(samples)}: the consistency calibration needs more clean "
                            "driving (no horizon judged)")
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


def fit_odometer_model(samples: Sequence[ConsistencySamples], persist_s: float,
                       wander_taus_s: Sequence[float] = ()) -> OdometerModel | None:
    """The along-track model of the module docstring (None: no comparison to fit);
    the wandering error's τ is the best fit of ``wander_taus_s`` (none: no such term)."""
    # every comparison the check made (none across a gap has an along-track residual; those
    # in the settling time after one do, and are judged as any other)
    sel = [s.along() for s in samples]
    a = np.concatenate([s.along_residual_m[m] for s, m in zip(samples, sel, strict=True)])
    if a.size < 10:
        return None
    d = np.concatenate([s.odometer_m[m] for s, m in zip(samples, sel, strict=True)])
    learnt = np.concatenate([s.learnt_m[m] for s, m in zip(samples, sel, strict=True)])
    age = np.concatenate([s.ages()[m] for s, m in zip(samples, sel, strict=True)])
    fits = []
    for tau in (*wander_taus_s, 0.0):
        wander = -2.0 * np.expm1(-age / tau) if tau > 0.0 else np.zeros(a.size)
        c, cost = _nonnegative_fit(np.stack([np.ones(a.size), wander, d ** 2,
                                             d ** 2 / learnt], axis=1), a ** 2)
        fits.append((cost, tau, c))
    _, tau, c = min(fits, key=lambda f: f[0])
    if c[0] <= 0.0:  # a noise floor is needed: σ_a must not vanish at a standstill
        c[0] = float(np.percentile(a ** 2, 5))
    model = OdometerModel(math.sqrt(c[0]), math.sqrt(c[2]), float(c[3]), persist_s,
                          math.sqrt(c[1]), tau if c[1] > 0.0 else 0.0)
    k = float(np.percentile(np.abs(a) / _along_sigma(model, d, learnt, age), 95))
    return replace(model, noise_m=model.noise_m * k, distance_sigma=model.distance_sigma * k,
                   learn_var=model.learn_var * k * k, wander_m=model.wander_m * k)


def _along_sigma(model: OdometerModel, odometer_m: NDArray[np.float64],
                 learnt_m: NDArray[np.float64], age_s: NDArray[np.float64]
                 ) -> NDArray[np.float64]:
    return np.array([model.sigma_m(d, n, a) for d, n, a in zip(odometer_m, learnt_m, age_s,
                                                                strict=True)])


def _calibrated_along_z(s: ConsistencySamples, sel: NDArray[np.bool_],
                        model: OdometerModel) -> NDArray[np.float64]:
    return np.abs(s.along_residual_m[sel]) / _along_sigma(model, s.odometer_m[sel],
                                                         s.learnt_m[sel], s.ages()[sel])


def along_mean_z2(samples: Sequence[ConsistencySamples], horizon_s: float,
                  model: OdometerModel) -> float:
    """The calibration drives' mean along-track z² over one horizon, each at most 1 (the
    prior of ``AlongLevel``)."""
    z = [_calibrated_along_z(s, sel, model) for s in samples
         if (sel := (s.horizon_s == horizon_s) & s.along()).any()]
    return float(np.mean(np.minimum(np.concatenate(z) ** 2, 1.0))) if z else 0.0


def leveled_along_z(z: NDArray[np.float64], t_s: NDArray[np.float64], mean_z2: float,
                    delay_s: float, config: ConsistencyConfig | None = None
                    ) -> NDArray[np.float64]:
    """One session's along-track z (time order) over the level ``AlongLevel`` gives each as
    the check runs it: the level read before the fix, then taught by it (the observing
    monitor trusts every fix)."""
    cfg = config or ConsistencyConfig()
    level = AlongLevel(mean_z2, delay_s, cfg.level_prior_n, cfg.level_memory_n, cfg.level_floor)
    out = np.empty(z.size)
    for i in range(z.size):
        out[i] = z[i] / level.level
        level.add(float(t_s[i]), float(z[i]))
        level.advance(float(t_s[i]))
    return out


def persistent_along_z(s: ConsistencySamples, horizon_s: float,
                       model: OdometerModel, mean_z2: float = 0.0) -> NDArray[np.float64]:
    """One session's along-track z over one horizon (over its level, when ``mean_z2`` is
    given), each the least over the last ``persist_s`` as the check's ``Persistence``
    holds it against its threshold (0 until a stretch that long); 0 where not compared."""
    of_horizon = s.horizon_s == horizon_s
    sel = of_horizon & s.along()
    if not sel.any():
        return np.zeros(0)
    z = _calibrated_along_z(s, sel, model)
    if mean_z2 > 0.0:
        z = leveled_along_z(z, s.sample_t_s[sel], mean_z2, max(HORIZONS_S))
    # every comparison of the horizon, as the check makes them: one not made is a 0
    compared = s.along()[of_horizon]
    every = np.zeros(compared.size)
    every[compared] = z
    persistence = Persistence(model.persist_s)
    least = [persistence.update(float(t), float(x))
             for t, x in zip(s.sample_t_s[of_horizon], every, strict=True)]
    return np.array([x if x is not None else 0.0 for x in least])[compared]
