"""Aggregation of evaluation runs into report.json, report.md and the ROC plot."""

from __future__ import annotations

import json
import math
import platform
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gpsguard_tools.attacks import DRIFT_ATTACKS
from gpsguard_tools.clean_alarms import ROW as PRODUCT_ROW
from gpsguard_tools.clean_alarms import CleanAlarm, alarm_time
from gpsguard_tools.evaluate import ROWS, TaskResult
from gpsguard_tools.metrics import delay_summary, median, summarise

PAPER_TABLE2 = {"turn-by-turn": 98.62, "stop": 99.96, "overshoot": 99.88, "small-bias": 98.38}
METRICS = ("accuracy", "sensitivity", "specificity", "auc", "offset_sensitivity",
           "offset_specificity")


def build_report(results: Sequence[TaskResult], profile: str, sessions: Sequence[str],
                 attack_kinds: Sequence[str], seconds: float, extra: dict[str, Any]) -> dict[str, Any]:
    by_key: dict[tuple[str, str], list[dict[str, float]]] = defaultdict(list)
    not_applicable: dict[tuple[str, str], int] = defaultdict(int)
    for result in results:
        for rec in result.records:
            if rec.applicable:
                by_key[(rec.row, rec.attack)].append(rec.metrics)
            else:
                not_applicable[(rec.row, rec.attack)] += 1
    detectors: dict[str, dict[str, Any]] = {}
    for row in ROWS:
        detectors[row] = {}
        for attack in attack_kinds:
            runs = by_key.get((row, attack), [])
            entry: dict[str, Any] = {m: summarise([r[m] for r in runs]) for m in METRICS}
            # a drift is found by the alarm, not by one epoch's displacement
            delay_key = "alarm_delay_s" if attack in DRIFT_ATTACKS else "detection_delay_s"
            entry["detection_delay_s"] = {"median": median([r[delay_key] for r in runs])}
            entry["alarm_delay_s"] = delay_summary([r["alarm_delay_s"] for r in runs])
            entry["runs"] = len(runs)
            entry["not_applicable"] = not_applicable.get((row, attack), 0)
            entry["missed_runs"] = sum(1 for r in runs if math.isnan(r[delay_key]))
            detectors[row][attack] = entry
    hours = sum(r.clean_hours for r in results)
    alarms: dict[str, list[CleanAlarm]] = defaultdict(list)
    for r in results:
        for row, listed in r.clean_alarms.items():
            alarms[row] += listed
    epochs = sum(r.epochs for r in results)
    return {
        "profile": profile,
        "sessions": list(sessions),
        "detectors": detectors,
        "clean": {row: clean_entry(alarms[row], hours) for row in ROWS},
        "timing": {"evaluate_seconds": seconds, "epochs": epochs,
                   "epochs_per_second_per_core": epochs / seconds / max(1, extra.get("jobs", 1))},
        "machine": f"{platform.machine()}, {platform.python_implementation()} "
                   f"{platform.python_version()}",
        **extra,
    }


def clean_entry(alarms: Sequence[CleanAlarm], hours: float) -> dict[str, Any]:
    """report.json's ``clean.<row>``: the count of alarms beside the time under alarm and
    the longest alarm, and every alarm."""
    return {"false_alarms_per_hour": len(alarms) / hours if hours else None,
            "false_alarms": len(alarms), "hours": hours, **alarm_time(alarms, hours),
            "alarms": [a.as_dict() for a in alarms]}


def _pct(stat: dict[str, float | None]) -> str:
    mean, std = stat.get("mean"), stat.get("std")
    if mean is None:
        return "n/a"
    return f"{100 * mean:.2f} ± {100 * (std or 0):.2f}"


def report_markdown(report: dict[str, Any]) -> str:
    attacks = list(next(iter(report["detectors"].values())).keys())
    lines = [f"# Evaluation — profile {report['profile']}", "",
             f"Sessions: {', '.join(report['sessions'])}; {report.get('repeats')} repeats, "
             f"seed {report.get('seed')}.", "",
             "Accuracy / sensitivity / specificity in % (mean ± std over runs) on the paper's "
             "label (this epoch's displacement is spoofed), AUC, median detection delay "
             "(drift attacks: onset to the first alarm); offset sensitivity: % of the "
             "epochs whose position is spoofed that raise the alarm.", ""]
    lines += ["| detector | attack | accuracy | sensitivity | specificity | AUC | delay (s) |"
              " offset sens. | runs | missed |", "|---|---|---|---|---|---|---|---|---|---|"]
    for row, per_attack in report["detectors"].items():
        for attack in attacks:
            e = per_attack[attack]
            auc = e["auc"]["mean"]
            delay = e["detection_delay_s"]["median"]
            lines.append(f"| {row} | {attack} | {_pct(e['accuracy'])} | {_pct(e['sensitivity'])}"
                         f" | {_pct(e['specificity'])} | "
                         f"{'n/a' if auc is None else f'{auc:.4f}'} | "
                         f"{'n/a' if delay is None else f'{delay:.2f}'} | "
                         f"{_pct(e['offset_sensitivity'])} | {e['runs']} | "
                         f"{e['missed_runs']} |")
    drifts = [a for a in attacks if a in DRIFT_ATTACKS]
    if drifts:
        lines += ["", "## Drift attacks: every run's alarm", "",
                  "Median alarm delay over the runs that alarmed, and over all runs with a "
                  "run never alarmed counted as never (never: half or more of them); runs "
                  "alarmed within 30 s and 60 s of the onset.", "",
                  "| detector | attack | median, alarmed (s) | median, all (s) | within 30 s |"
                  " within 60 s | runs |", "|---|---|---|---|---|---|---|"]
        for row, per_attack in report["detectors"].items():
            for attack in drifts:
                d = per_attack[attack]["alarm_delay_s"]
                alarmed, whole = d["median"], d["median_counting_missed"]
                every = [x for x in d["sorted"] if x is not None]
                lines.append(f"| {row} | {attack} | "
                             f"{'n/a' if alarmed is None else f'{alarmed:.2f}'} | "
                             f"{'never' if whole is None else f'{whole:.2f}'} | "
                             f"{sum(x <= 30.0 for x in every)} | "
                             f"{sum(x <= 60.0 for x in every)} | {len(d['sorted'])} |")
    lines += ["", "## Against the paper's Table 2 (accuracy %)", "",
              "| attack | published | " + " | ".join(ROWS) + " |",
              "|---|---|" + "---|" * len(ROWS)]
    for attack, paper in PAPER_TABLE2.items():
        cells = []
        for row in ROWS:
            mean = report["detectors"][row].get(attack, {}).get("accuracy", {}).get("mean")
            cells.append("n/a" if mean is None else f"{100 * mean:.2f}")
        lines.append(f"| {attack} | {paper:.2f} | " + " | ".join(cells) + " |")
    lines += _clean_lines(report["clean"], report.get("fixes"))
    t = report["timing"]
    lines += ["", f"Wall time {t['evaluate_seconds']:.1f} s for {t['epochs']:,} epoch updates "
              f"({t['epochs_per_second_per_core']:,.0f} epochs/s per core) on "
              f"{report['machine']}."]
    if report.get("command"):
        lines += ["", f"Command: `{report['command']}`"]
    return "\n".join(lines) + "\n"


def _clean_lines(clean: dict[str, dict[str, Any]],
                 fixes: dict[str, dict[str, Any]] | None) -> list[str]:
    lines = ["", "## Clean drives", ""]
    if fixes:
        decimated = sum(f["dropped"].get("decimated", 0) for f in fixes.values())
        lines += [f"Fixes judged (gpsguard row): {sum(f['judged'] for f in fixes.values()):,}"
                  f" of {sum(f['read'] for f in fixes.values()):,} read ({decimated:,} of them"
                  " decimated to one per 0.1 s epoch).", ""]
    lines += ["Every alarm on a clean drive is false. Beside the count: the time under alarm "
              "(s, and % of the clean driving) and the longest alarm; an alarm still raised "
              "at a drive's end counts up to that end. Apart from them, the time unverified: "
              "after an alarm ended because the dead-reckoned track grew too old to tell the "
              "GPS from its own drift, until the horizons vouch again.", "",
              "| detector | false alarms | per hour | under alarm | longest alarm | unverified |",
              "|---|---|---|---|---|---|"]
    for row, c in clean.items():
        per_hour, fraction = c["false_alarms_per_hour"], c["alarm_fraction"]
        lines.append(f"| {row} | {c['false_alarms']} in {c['hours']:.2f} h | "
                     f"{'n/a' if per_hour is None else f'{per_hour:.2f}'} | "
                     f"{c['alarm_s']:.1f} s"
                     f"{'' if fraction is None else f' ({100 * fraction:.2f} %)'} | "
                     f"{c['longest_alarm_s']:.1f} s | {c.get('unverified_s', 0.0):.1f} s |")
    listed = clean[PRODUCT_ROW]["alarms"]
    lines += ["", f"### Every alarm of {PRODUCT_ROW} on the clean drives", "",
              "Onset in s from the drive's first fix; the other rows' alarms are in "
              "report.json (`clean.<row>.alarms`).", ""]
    if not listed:
        return [*lines, "None."]
    lines += ["| session | onset | UTC | type | raised by | cleared | lasted | then unverified |",
              "|---|---|---|---|---|---|---|---|"]
    for a in listed:
        cleared = (a["ended"] if a["cleared_s"] is None
                   else f"at {a['cleared_s']:.1f} s: {a['ended']}")
        cells = [a["session"], f"{a['onset_s']:.1f} s", a["onset_utc"], a["attack"],
                 a["raised_by"]["text"], cleared, f"{a['duration_s']:.1f} s",
                 f"{a.get('unverified_s', 0.0):.1f} s"]
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |")
    return lines


def write_report(report: dict[str, Any], results: Sequence[TaskResult], report_dir: Path) -> None:
    report_dir.mkdir(parents=True, exist_ok=True)
    (report_dir / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
    (report_dir / "report.md").write_text(report_markdown(report))
    from gpsguard_tools.plots import plot_roc, roc_points

    pooled: dict[str, dict[str, tuple[Any, Any]]] = defaultdict(dict)
    keys = sorted({k for r in results for k in r.roc})
    for row, attack in keys:
        parts = [r.roc[(row, attack)] for r in results if (row, attack) in r.roc]
        y = np.concatenate([p[0] for p in parts])
        s = np.concatenate([p[1] for p in parts])
        pooled[row][attack] = roc_points(y, s)
    plot_roc(pooled, report_dir / "roc.png", f"ROC per attack — {report['profile']}")
