"""Per-run detection metrics: the paper's per-epoch accuracy, plus AUC and delays
(the clean drives' alarms: ``clean_alarms``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class RunMetrics:
    accuracy: float
    sensitivity: float
    specificity: float
    auc: float
    detection_delay_s: float
    """Onset → first flagged attacked epoch; NaN when the attack was never flagged."""
    attacked_epochs: int
    scored_epochs: int
    offset_sensitivity: float = math.nan
    """Fraction of the epochs whose position is spoofed (offset label) that raise the alarm."""
    offset_specificity: float = math.nan
    alarm_delay_s: float = math.nan
    """Onset → first alarm on an epoch whose position is spoofed; NaN when never alarmed."""
    offset_epochs: int = 0


def roc_auc(labels: NDArray[np.bool_], scores: NDArray[np.float64]) -> float:
    """Area under the ROC curve (Mann–Whitney, ties counted half); NaN without both classes."""
    pos, neg = int(labels.sum()), int((~labels).sum())
    if pos == 0 or neg == 0:
        return math.nan
    order = np.argsort(scores, kind="mergesort")
    s = scores[order]
    ranks = np.empty(s.size)
    # average ranks over ties
    _, start, counts = np.unique(s, return_index=True, return_counts=True)
    for first, count in zip(start, counts, strict=True):
        ranks[first:first + count] = first + (count + 1) / 2.0
    rank_of = np.empty(s.size)
    rank_of[order] = ranks
    return float((rank_of[labels].sum() - pos * (pos + 1) / 2.0) / (pos * neg))


def run_metrics(scored: NDArray[np.bool_], attacked: NDArray[np.bool_],
                flagged: NDArray[np.bool_], scores: NDArray[np.float64],
                epoch_t_s: NDArray[np.float64], onset_s: float,
                offset: NDArray[np.bool_] | None = None,
                alarmed: NDArray[np.bool_] | None = None) -> RunMetrics:
    """Metrics over the ``scored`` epochs (those with a GPS fix) of one run.

    ``attacked``/``flagged`` are the paper's per-epoch label and verdict; ``offset`` (the
    position is spoofed) and ``alarmed`` (the monitor's alarm, latched or not) give the
    offset metrics. Without them the offset metrics are NaN.
    """
    y = attacked[scored]
    f = flagged[scored]
    tp = int(np.sum(y & f))
    tn = int(np.sum(~y & ~f))
    pos, neg = int(y.sum()), int((~y).sum())
    hits = np.flatnonzero(attacked & flagged & scored)
    delay = float(epoch_t_s[hits[0]] - onset_s) if hits.size else math.nan
    off_sens = off_spec = alarm_delay = math.nan
    off_pos = 0
    if offset is not None and alarmed is not None:
        o, a = offset[scored], alarmed[scored]
        off_pos, off_neg = int(o.sum()), int((~o).sum())
        off_sens = int(np.sum(o & a)) / off_pos if off_pos else math.nan
        off_spec = int(np.sum(~o & ~a)) / off_neg if off_neg else math.nan
        first = np.flatnonzero(offset & alarmed & scored)
        alarm_delay = float(epoch_t_s[first[0]] - onset_s) if first.size else math.nan
    return RunMetrics(
        accuracy=(tp + tn) / max(1, y.size),
        sensitivity=tp / pos if pos else math.nan,
        specificity=tn / neg if neg else math.nan,
        auc=roc_auc(y, scores[scored]),
        detection_delay_s=delay,
        attacked_epochs=pos,
        scored_epochs=int(y.size),
        offset_sensitivity=off_sens,
        offset_specificity=off_spec,
        alarm_delay_s=alarm_delay,
        offset_epochs=off_pos,
    )


def summarise(values: list[float]) -> dict[str, float | None]:
    arr = np.asarray([v for v in values if not math.isnan(v)])
    if arr.size == 0:
        return {"mean": None, "std": None}
    return {"mean": float(arr.mean()), "std": float(arr.std())}


def median(values: list[float]) -> float | None:
    arr = np.asarray([v for v in values if not math.isnan(v)])
    return float(np.median(arr)) if arr.size else None


def delay_summary(delays: list[float]) -> dict[str, Any]:
    """Per-run delays (NaN: never alarmed): the median over the alarmed runs, the median of
    all of them with a missed run counted as never (None when that is never), and every
    delay in ascending order, the missed ones as None at the end."""
    alarmed = sorted(d for d in delays if not math.isnan(d))
    missed = len(delays) - len(alarmed)
    every = np.asarray(alarmed + [math.inf] * missed)
    whole = float(np.median(every)) if every.size else math.inf
    return {"median": median(delays),
            "median_counting_missed": whole if math.isfinite(whole) else None,
            "sorted": [*alarmed, *[None] * missed]}
