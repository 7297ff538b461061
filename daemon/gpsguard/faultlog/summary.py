"""What an engineer reads about one event: its time series and its summary, as plain data.

Both read the records as they are: a field an older daemon did not write, or a damaged
value (a string where a number belongs), is missing (NaN / None), never an error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gpsguard.faultlog.reader import Event, freeze_files


def number(value: Any) -> float:
    """``value`` as a finite float, else NaN (None, text, bool, inf are not measurements)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return math.nan
    return float(value) if math.isfinite(value) else math.nan


def _field(record: dict[str, Any], flat: str, nested: tuple[str, str]) -> Any:
    """A sample's ``flat`` field, or the onset/clear's ``nested`` one (object, key)."""
    if flat in record:
        return record[flat]
    outer = record.get(nested[0])
    return outer.get(nested[1]) if isinstance(outer, dict) else None


def _flag(value: Any) -> float:
    return float(value) if isinstance(value, bool) else math.nan


@dataclass
class Series:
    """An event's records as columns, in time order; time in s from the onset.

    ``anomalous`` and ``latched`` are 1.0 / 0.0, NaN where a record does not say.
    """

    t_s: list[float] = field(default_factory=list)
    displacement_error_m: list[float] = field(default_factory=list)
    threshold_m: list[float] = field(default_factory=list)
    epsilon_m: list[float] = field(default_factory=list)
    mu_m: list[float] = field(default_factory=list)
    score: list[float] = field(default_factory=list)
    consistency_score: list[float] = field(default_factory=list)
    anomalous: list[float] = field(default_factory=list)
    latched: list[float] = field(default_factory=list)
    clear_s: float | None = None
    samples: int = 0


def event_series(event: Event) -> Series:
    """The onset, sample and clear records of ``event`` as a ``Series``."""
    t0 = number((event.onset or {}).get("monotonic_s"))
    records = [r for r in [event.onset, *event.samples, event.clear] if r]
    if math.isnan(t0):  # the onset was lost: time from the first record that has one
        times = [number(r.get("monotonic_s")) for r in records]
        t0 = min((t for t in times if not math.isnan(t)), default=0.0)
    rows = []
    for r in records:
        t = number(r.get("monotonic_s"))
        if math.isnan(t):
            continue
        is_sample = r.get("kind") == "sample"
        rows.append((t - t0, number(r.get("displacement_error_m")),
                     number(_field(r, "threshold_m", ("thresholds", "displacement_m"))),
                     number(r.get("epsilon_m")),
                     number(_field(r, "adaptive_mu_m", ("adaptive", "mu_m"))),
                     number(r.get("score")),
                     number(_field(r, "consistency_score", ("consistency", "score"))),
                     _flag(r.get("anomalous")) if is_sample else math.nan,
                     _flag(r.get("latched"))))
    rows.sort(key=lambda row: row[0])
    series = Series(samples=len(event.samples))
    names = ("t_s", "displacement_error_m", "threshold_m", "epsilon_m", "mu_m", "score",
             "consistency_score", "anomalous", "latched")
    for name, column in zip(names, zip(*rows, strict=True), strict=True) if rows else ():
        setattr(series, name, list(column))
    clear_t = number((event.clear or {}).get("monotonic_s"))
    series.clear_s = None if math.isnan(clear_t) else clear_t - t0
    return series


def _peak(t_s: list[float], values: list[float]) -> tuple[float, float] | None:
    """(value, time) of the largest value, or None when there is none."""
    pairs = [(v, t) for t, v in zip(t_s, values, strict=True) if not math.isnan(v)]
    return max(pairs) if pairs else None


def _text(value: Any) -> str | None:
    return value if isinstance(value, str) else None


def _position(onset: dict[str, Any]) -> dict[str, float] | None:
    fix = onset.get("gps_fix")
    if not isinstance(fix, dict):
        return None
    lat, lon = number(fix.get("lat_deg")), number(fix.get("lon_deg"))
    return None if math.isnan(lat) or math.isnan(lon) else {"lat_deg": lat, "lon_deg": lon}


def _at(series: Series, column: list[float], t_s: float) -> float | None:
    value = column[series.t_s.index(t_s)]
    return None if math.isnan(value) else value


def summarize(event: Event, directory: Path) -> dict[str, Any]:
    """The summary ``gpsguard faults show`` prints, as JSON data (None = not recorded).

    ``peaks`` holds each error's largest value, when (s from the onset), and what it is
    judged against at that moment: the displacement error against the static threshold
    and the adaptive bound μ + ε, the consistency score against 1.
    """
    onset, clear = event.onset or {}, event.clear or {}
    series = event_series(event)
    peaks: dict[str, Any] = {}
    peak = _peak(series.t_s, series.displacement_error_m)
    if peak is not None:
        mu, eps = _at(series, series.mu_m, peak[1]), _at(series, series.epsilon_m, peak[1])
        peaks["displacement_error_m"] = {
            "value": peak[0], "at_s": peak[1],
            "threshold_m": _at(series, series.threshold_m, peak[1]), "epsilon_m": eps,
            "mu_plus_epsilon_m": None if mu is None or eps is None else mu + eps}
    peak = _peak(series.t_s, series.consistency_score)
    if peak is not None:
        peaks["consistency_score"] = {"value": peak[0], "at_s": peak[1], "threshold": 1.0}
    duration = number(clear.get("duration_s"))
    return {
        "event_id": event.event_id,
        "attack_type": _text(clear.get("attack_type")) or _text(onset.get("attack_type")),
        "onset_utc": _text(onset.get("time_utc")), "clear_utc": _text(clear.get("time_utc")),
        "open": event.clear is None,
        "duration_s": None if math.isnan(duration) else duration,
        "last_record_s": max(series.t_s) if series.t_s else None,
        "position": _position(onset),
        "latched": onset.get("latched") if isinstance(onset.get("latched"), bool) else None,
        "alarm_state": {"onset": _text(onset.get("alarm_state")),
                        "clear": _text(clear.get("alarm_state"))},
        "max_score": event.max_score,
        "peaks": peaks,
        "cleared_because": _text(clear.get("cleared_because")),
        "samples": len(event.samples),
        "onset_recorded": event.onset is not None,
        "freeze_frame": [{"path": str(p.relative_to(directory) if p.is_relative_to(directory)
                                      else p),
                          "bytes": p.stat().st_size if p.is_file() else None}
                         for p in freeze_files(event, directory)],
    }
