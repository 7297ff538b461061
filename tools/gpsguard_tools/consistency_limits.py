"""The consistency check's thresholds for a target false-alarm rate, bounded in n.

Each horizon has three tests that raise an alarm — z over its threshold, the CUSUM over its
level, the persistent along-track z over its threshold — and each gets a share of the
target rate. Each threshold comes from the tail of its clean figure over the calibration
drives with the upper confidence bounds in the number of independent exceedances seen
(``tail_bound``), as the static thresholds do:

- z: its tail per fix, the extremal index counting the clusters. Over a 60 s horizon
  consecutive z share 59 s of their displacement: they cross a level in long runs, and a
  few minutes hold only a few independent large ones, which the bound sees.
- CUSUM: the peaks of its excursions (``tail_bound.fit_peaks``), each one exceedance.
- along-track: its z as the check's ``Persistence`` holds it, with the extremal index.

The error model is fitted on the same few minutes. Its scale (σ scaled so the 95th
percentile of r/σ is 1) needs no bound within them: every threshold is fitted to z
computed with that σ, and the tail fit, the slack percentile and the CUSUM peaks all scale
with z, so a σ off by a factor c gives thresholds off by 1/c and the same decisions (the
CUSUM floor aside). What matters is how well it fits driving not seen: the scale of z
varies from one stretch of driving to the next (speeds, roads, the receiver's wander), and
a few stretches tell that spread only roughly. So the drives are cut into ``BLOCK_S``
stretches and ``tail_bound.scale_bound`` bounds, from the spread of their 99th
percentiles, how much larger the scale of the driving to come may be: the z thresholds
are raised by the bound on the typical stretch's scale; the receiver's CUSUM slack (which
one stretch on a larger scale would integrate into an alarm) by the bound on one new
stretch's.

Where a test has too little to fit (fewer than two exceedances) it keeps the rule of the
largest clean figure × a margin: ``MIN_Z_MARGIN`` for z and along-track, ``CUSUM_MARGIN``
for the CUSUM. The CUSUM level is never below ``MIN_CUSUM_LEVEL``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.consistency import (
    ConsistencyCalibration,
    ErrorModel,
    HorizonLimits,
    OdometerModel,
)
from gpsguard.errors import BadInputError
from gpsguard_tools.calibrate_consistency import (
    CUSUM_MARGIN,
    CUSUM_SLACK,
    HORIZONS_S,
    MIN_CUSUM_LEVEL,
    MIN_Z_MARGIN,
    ConsistencySamples,
    along_mean_z2,
    persistent_along_z,
)
from gpsguard_tools.tail_bound import TailFit, cusum_peaks, fit_peaks, fit_tail, scale_bound

HORIZON_TESTS = ("z_threshold", "cusum_threshold", "odometer_threshold")
"""The tests of each horizon that raise an alarm (their ``HorizonLimits`` keys)."""


def prediction_key(horizon_s: float, test: str) -> str:
    """The ``metadata.false_alarms`` key of one horizon's test."""
    return f"consistency_{horizon_s:g}s_{test}"


def horizon_z(samples: Sequence[ConsistencySamples], model: ErrorModel,
              horizon_s: float) -> list[NDArray[np.float64]]:
    """Each drive's z over one horizon, in time order, as the check computes it."""
    per_session = []
    for s in samples:
        sel = s.horizon_s == horizon_s
        z = s.residual_m[sel] / np.array([
            model.sigma_m(x, y, a) for x, y, a in zip(s.distance_m[sel], s.lever_m_s[sel],
                                                      s.ages()[sel], strict=True)])
        if s.gaps().any():
            z = np.where(s.gaps()[sel], z / model.gap_sigma_factor, z)
        per_session.append(z)
    return per_session


BLOCK_S = 60.0
"""The stretches of driving whose spread bounds the scale of z on driving to come."""
SCALE_QUANTILE = 0.99
"""The quantile of z whose spread between stretches ``scale_bound`` measures."""


def blocks(samples: Sequence[ConsistencySamples], horizon_s: float,
           per_session: Sequence[NDArray[np.float64]]) -> list[NDArray[np.float64]]:
    """Each drive's z over one horizon (``per_session``, from ``horizon_z``) cut into
    ``BLOCK_S`` stretches of its fixes' times."""
    out = []
    for s, z in zip(samples, per_session, strict=True):
        t = s.sample_t_s[s.horizon_s == horizon_s] if s.sample_t_s.size == s.horizon_s.size \
            else np.arange(z.size) * 0.1
        if z.size == 0:
            continue
        index = np.floor((t - t[0]) / BLOCK_S).astype(int)
        out += [z[index == k] for k in range(int(index.max()) + 1)]
    return out


def _bounded(fit: TailFit | None, share_per_hour: float, fallback: float, floor: float,
             key: str, predictions: dict[str, dict[str, float]], scale: float = 1.0) -> float:
    """The threshold of one test: the fit's bound (``fallback`` without a fit) × ``scale``,
    at least ``floor``; records under ``key`` what the fit predicts of it (at the scale
    seen, i.e. of the threshold over ``scale``) and the scale."""
    bound = fit.threshold(share_per_hour) if fit is not None else fallback
    threshold = max(floor, bound * scale)
    if fit is not None:
        predictions[key] = {**fit.prediction(threshold / scale, share_per_hour),
                            "threshold": threshold, "scale_bound": scale}
    return threshold


def horizon_limits(samples: Sequence[ConsistencySamples], model: ErrorModel,
                   share_per_hour: float, hours: float,
                   slack_percentile: float | None = None,
                   odometer: OdometerModel | None = None, levels: bool = False
                   ) -> tuple[tuple[HorizonLimits, ...], dict[str, dict[str, float]]]:
    """Every horizon's z threshold, CUSUM slack and level (and along-track threshold with
    ``odometer``, over each drive's own level with ``levels``), each set for
    ``share_per_hour`` false alarms per hour from ``hours`` of clean driving; and per test
    what the fit predicts (``prediction_key`` → ``TailFit.prediction``).
    ``slack_percentile``: the slack is that percentile of the clean z (not ``CUSUM_SLACK``
    × the threshold)."""
    limits = []
    predictions: dict[str, dict[str, float]] = {}
    for h in HORIZONS_S:
        per_session = horizon_z(samples, model, h)
        all_z = np.concatenate(per_session)
        if all_z.size == 0:
            raise BadInputError(f"{', '.join(s.session for s in samples)}: the consistency "
                                f"calibration needs more clean driving (no fix judged over "
                                f"the {h:g} s horizon)")
        # the z of driving to come may be on a larger scale than that of the few
        # stretches seen: every threshold on z is raised by that bound
        stretches = blocks(samples, h, per_session)
        z_threshold = _bounded(fit_tail(per_session, hours), share_per_hour,
                               MIN_Z_MARGIN * float(all_z.max()), 0.0,
                               prediction_key(h, "z_threshold"), predictions,
                               scale_bound(stretches, SCALE_QUANTILE))
        slack = CUSUM_SLACK * z_threshold
        if slack_percentile is not None:
            # the CUSUM sums every z above its slack: one stretch of driving on a larger
            # scale than the slack would cross it, so the slack bounds one stretch
            slack = min(slack, float(np.percentile(all_z, slack_percentile)) * scale_bound(
                stretches, slack_percentile / 100.0, one_stretch=True))
        peaks = [cusum_peaks(z, slack) for z in per_session]
        largest = max((float(p.max()) for p in peaks if p.size), default=0.0)
        level = _bounded(fit_peaks(peaks, hours), share_per_hour, CUSUM_MARGIN * largest,
                         MIN_CUSUM_LEVEL, prediction_key(h, "cusum_threshold"), predictions)
        along_threshold, mean_z2 = math.inf, 0.0
        if odometer is not None:
            mean_z2 = along_mean_z2(samples, h, odometer) if levels else 0.0
            along = [persistent_along_z(s, h, odometer, mean_z2) for s in samples]
            along_max = max((float(z.max()) for z in along if z.size), default=0.0)
            if along_max > 0.0:
                along_threshold = _bounded(fit_tail(along, hours), share_per_hour,
                                           MIN_Z_MARGIN * along_max, 0.0,
                                           prediction_key(h, "odometer_threshold"),
                                           predictions)
        limits.append(HorizonLimits(h, z_threshold, slack, level, along_threshold, mean_z2))
    return tuple(limits), predictions


def consistency_section(cal: ConsistencyCalibration, samples: Sequence[ConsistencySamples]
                        ) -> dict[str, Any]:
    """The calibration file's ``consistency`` object."""
    m = cal.model
    return {
        "gps_noise_m": m.gps_noise_m,
        "distance_sigma": m.distance_sigma,
        "bias_sigma_rps": m.bias_sigma_rps,
        "track_distance_sigma": m.track_distance_sigma,
        **({"markov_sigma_m": m.markov_sigma_m, "markov_tau_s": m.markov_tau_s}
           if m.markov_sigma_m > 0 else {}),
        **({"gap_sigma_factor": m.gap_sigma_factor} if m.gap_sigma_factor != 1.0 else {}),
        **({"odometer": {"noise_m": o.noise_m, "distance_sigma": o.distance_sigma,
                         "learn_var": o.learn_var, "persist_s": o.persist_s,
                         "wander_m": o.wander_m, "wander_tau_s": o.wander_tau_s}}
           if (o := cal.odometer) is not None else {}),
        "horizons": [{"horizon_s": h.horizon_s, "z_threshold": h.z_threshold,
                      "cusum_slack": h.cusum_slack, "cusum_threshold": h.cusum_threshold,
                      **({"odometer_threshold": h.odometer_threshold}
                         if math.isfinite(h.odometer_threshold) else {}),
                      **({"odometer_mean_z2": h.odometer_mean_z2}
                         if h.odometer_mean_z2 > 0.0 else {})}
                     for h in cal.horizons],
        "fixes_used": int(sum(s.residual_m.size for s in samples)),
    }
