"""``gpsguard faults plot``: one event on one page, for an engineer.

Left, the GPS track against the track dead-reckoned from the onset's fix. Right, over time
from the onset: the displacement error against the static threshold and the adaptive bound
μ + ε (log axis, so an attack of centimetres and a snap-back of hundreds of metres both
show); the per-epoch score and the consistency score against their threshold, 1; and which
check held the alarm. matplotlib is imported here only, when a plot is asked for.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from gpsguard.faultlog.reader import Event
from gpsguard.faultlog.summary import Series, event_series, summarize
from gpsguard.faultlog.track import MissingFreezeFrame, Track, event_track

EVENT_COLOUR = "#fbe3e3"
DPI = 110


def plot_event(event: Event, directory: Path, out: Path, dbc: Path | None = None) -> Path:
    """Write the PNG for ``event`` to ``out``; returns ``out``. A missing freeze frame
    leaves the track panel empty, with a note; an undecodable one raises ValueError."""
    event_figure(event, directory, dbc).savefig(out, dpi=DPI)
    return out


def event_figure(event: Event, directory: Path, dbc: Path | None = None) -> Any:
    """The event's matplotlib ``Figure``: axes ``track``, ``error``, ``scores``, ``alarm``
    (their labels), in that order."""
    from matplotlib.figure import Figure

    try:
        track: Track | str = event_track(event, directory, dbc)
    except MissingFreezeFrame as exc:
        track = str(exc)
    series = event_series(event)
    summary = summarize(event, directory)
    fig = Figure(figsize=(13, 6.5), layout="constrained")
    grid = fig.add_gridspec(3, 2, width_ratios=(1, 1.5), height_ratios=(3, 2, 0.9))
    ax_track = fig.add_subplot(grid[:, 0], label="track")
    ax_err = fig.add_subplot(grid[0, 1], label="error")
    ax_scores = fig.add_subplot(grid[1, 1], sharex=ax_err, label="scores")
    ax_alarm = fig.add_subplot(grid[2, 1], sharex=ax_err, label="alarm")
    _draw_track(ax_track, track)
    end_s = series.clear_s if series.clear_s is not None else max(series.t_s, default=0.0)
    for ax in (ax_err, ax_scores):
        ax.axvspan(0.0, end_s, color=EVENT_COLOUR, zorder=0)
        _mark_onset_and_clear(ax, series)
        ax.grid(True, which="major", alpha=0.3)
    _draw_errors(ax_err, series)
    _draw_scores(ax_scores, series)
    _draw_alarm(ax_alarm, series, end_s)
    fig.suptitle(_title(summary), fontsize="large")
    return fig


def _title(summary: dict[str, Any]) -> str:
    kind = summary["attack_type"] or "unknown type"
    onset = summary["onset_utc"] or "onset not recorded"
    if summary["duration_s"] is not None:
        lasted = f"cleared after {summary['duration_s']:.1f} s"
    elif summary["last_record_s"] is not None:
        lasted = f"open ({summary['last_record_s']:.1f} s recorded)"
    else:
        lasted = "open"
    why = summary["cleared_because"]
    line = f"{kind} · {onset} · {lasted} · event {summary['event_id']}"
    if why:
        line += "\n" + textwrap.shorten(f"cleared: {why}", 150)
    return line


def _draw_track(ax: Any, track: Track | str) -> None:
    ax.set(xlabel="east (m)", ylabel="north (m)", title="track around the onset (freeze frame)")
    if isinstance(track, str):
        ax.text(0.5, 0.5, textwrap.fill(track, 40, break_on_hyphens=False), ha="center", va="center",
                transform=ax.transAxes, color="0.3")
        ax.set_xticks([])
        ax.set_yticks([])
        return
    east, north = track.gps_en
    k = track.onset_index
    ax.plot(east[:k + 1], north[:k + 1], ".", ms=2, color="0.55", zorder=4,
            label="GPS before the onset")
    ax.plot(east[k:], north[k:], ".", ms=2.5, color="tab:blue", zorder=4,
            label="GPS from the onset")
    if track.dr_en is not None:
        dr_east, dr_north = track.dr_en
        ax.plot(dr_east, dr_north, "-", lw=2.5, color="tab:orange", alpha=0.7, zorder=2,
                label="dead reckoning from the onset (CAN)")
        ax.plot(dr_east[-1:], dr_north[-1:], "o", ms=6, color="tab:orange", mec="white",
                zorder=6, label="end of the dead reckoning")
    if track.onset_en is not None:
        ax.plot(*track.onset_en, "*", ms=14, color="tab:red", label="onset fix", zorder=3)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncols=2, fontsize="small")


def _mark_onset_and_clear(ax: Any, series: Series) -> None:
    ax.axvline(0.0, color="tab:red", lw=1.2)
    if series.clear_s is not None:
        ax.axvline(series.clear_s, color="tab:green", lw=1.2)


def _label(text: str, values: list[float]) -> str:
    """``text``, saying so when no record carries the value (an older daemon's log)."""
    return text if any(not math.isnan(v) for v in values) else f"{text} (not recorded)"


def _positive(values: list[float]) -> np.ndarray[Any, np.dtype[np.float64]]:
    """NaN where a value cannot be drawn on a log axis."""
    array = np.asarray(values, dtype=np.float64)
    return np.where(array > 0, array, np.nan)


def _draw_errors(ax: Any, series: Series) -> None:
    t = np.asarray(series.t_s, dtype=np.float64)
    ax.plot(t, _positive(series.displacement_error_m), ".-", ms=2.5, lw=0.8, color="tab:blue",
            label=_label("displacement error |d_gps − d_pred|", series.displacement_error_m))
    ax.step(t, _positive(series.threshold_m), "--", where="post", color="tab:red",
            label=_label("static threshold", series.threshold_m))
    bound = np.asarray(series.mu_m, dtype=np.float64) + np.asarray(series.epsilon_m)
    ax.step(t, _positive(list(bound)), ":", where="post", color="tab:purple", lw=1.5,
            label=_label("adaptive bound μ + ε", list(bound)))
    ax.set_yscale("log")
    ax.set_ylabel("metres (log)")
    note = "" if series.samples else " — no sample records: onset and clear only"
    ax.set_title("per-epoch displacement error" + note, fontsize="medium")
    ax.legend(loc="best", fontsize="small", framealpha=0.8)
    ax.tick_params(labelbottom=False)


def _draw_scores(ax: Any, series: Series) -> None:
    t = np.asarray(series.t_s, dtype=np.float64)
    ax.plot(t, _positive(series.score), "-", lw=0.9, color="tab:blue",
            label=_label("per-epoch score (max over the checks)", series.score))
    ax.plot(t, _positive(series.consistency_score), "-", lw=1.2, color="tab:green",
            label=_label("consistency score (horizons)", series.consistency_score))
    ax.axhline(1.0, color="tab:red", ls="--", lw=1, label="threshold (1)")
    ax.set_yscale("log")
    ax.set_ylabel("score / threshold (log)")
    ax.legend(loc="best", fontsize="small", framealpha=0.8)
    ax.tick_params(labelbottom=False)


def _draw_alarm(ax: Any, series: Series, end_s: float) -> None:
    """Three bands: the alarm (onset to clear), the per-epoch checks, the latch."""
    t = np.asarray(series.t_s, dtype=np.float64)
    rows = (("latched (horizons)", series.latched, "tab:green"),
            ("per-epoch checks", series.anomalous, "tab:blue"))
    for i, (_, flags, colour) in enumerate(rows):
        on = np.nan_to_num(np.asarray(flags, dtype=np.float64)) > 0.5
        ax.fill_between(t, i + 0.1, i + 0.9, where=on, step="post", color=colour, lw=0)
        if all(math.isnan(f) for f in flags):
            ax.text(0.5, i + 0.5, "not recorded", transform=ax.get_yaxis_transform(),
                    ha="center", va="center", fontsize="small", color="0.4")
    ax.fill_between([0.0, end_s], 2.1, 2.9, color="tab:red", lw=0)
    ax.set_yticks([0.5, 1.5, 2.5], [rows[0][0], rows[1][0], "alarm raised"], fontsize="small")
    ax.set_ylim(0, 3)
    ax.set_xlabel("time from the onset (s)")
    if series.clear_s is None and not math.isnan(end_s):
        ax.annotate("still open", (end_s, 2.5), xytext=(4, 0), textcoords="offset points",
                    va="center", fontsize="small")
