"""Every alarm a monitor raises on clean drives, what raised it, and how it ended.

    python -m gpsguard_tools.clean_alarms SESSIONS...

A clean drive has no attack, so every alarm is false, and a count of onsets hides an alarm
that never clears. Per alarm: the session, its onset (s from the drive's first fix, and
UTC), its type, the check that raised it with its figure against its threshold, and when
and why it cleared, or that it was still raised at the drive's end (then it lasted up to
that end). An alarm that went ``unverified`` (the dead-reckoned track grew too old to tell
the GPS from its own drift) ended there, with that reason; the unverified time that followed
(until ``calm``, a new alarm or the drive's end) is counted apart, not under alarm.
``gpsguard evaluate`` lists every row's alarms with ``list_alarms``
(report.json ``clean.<row>``); the command lists the bundled ``gpsguard`` row's.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.alarm import AlarmState
from gpsguard.core.consistency import ConsistencyResult
from gpsguard.core.epoch import EpochMonitor
from gpsguard.core.monitor import GpsFix, Monitor, Verdict
from gpsguard.errors import CommandError
from gpsguard_tools.baselines import Chi2GateMonitor
from gpsguard_tools.prepare import PreparedDrive, monitor_verdicts

ROW = "gpsguard"
STILL_RAISED = "still raised at the drive's end"


@dataclass(frozen=True)
class RaisedBy:
    """The check that raised an alarm, and its figure against its threshold at the onset."""

    check: str
    figure: float
    threshold: float
    unit: str
    """Of the figure and the threshold ("" for a test statistic)."""
    residual_m: float | None = None
    """A horizon's GPS − dead-reckoned distance at the onset (None: a per-epoch check)."""

    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        residual = "" if self.residual_m is None else f", residual {self.residual_m:.2f} m"
        return (f"{self.check}: {self.figure:.3g}{unit} against {self.threshold:.3g}{unit}"
                f"{residual}")


@dataclass(frozen=True)
class CleanAlarm:
    session: str
    onset_s: float
    """From the drive's first fix."""
    onset_utc: str
    duration_s: float
    attack: str
    raised_by: RaisedBy
    cleared_s: float | None
    """When it cleared, from the drive's first fix (None: still raised at the drive's end)."""
    ended: str
    """Why it cleared (``STILL_RAISED``: it did not)."""
    unverified_s: float = 0.0
    """Time unverified after it ended (s; 0: it cleared, or is still raised)."""

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["raised_by"]["text"] = self.raised_by.text()
        return out

    def line(self) -> str:
        cleared = (STILL_RAISED if self.cleared_s is None
                   else f"cleared at {self.cleared_s:.1f} s: {self.ended}")
        if self.unverified_s > 0.0:
            cleared += f"; then unverified for {self.unverified_s:.1f} s"
        return (f"{self.session}  {self.onset_s:7.1f} s ({self.onset_utc})  "
                f"{self.duration_s:6.1f} s  {self.attack}, raised by {self.raised_by.text()}; "
                f"{cleared}")


def utc_text(unix_s: float) -> str:
    """ISO 8601 UTC to the millisecond, e.g. ``2026-12-21T19:25:03.100Z``."""
    stamp = datetime.fromtimestamp(unix_s, tz=UTC).isoformat(timespec="milliseconds")
    return stamp.replace("+00:00", "Z")


def _largest(candidates: Sequence[tuple[str, float, float, str]], score: float) -> RaisedBy:
    """The candidate whose figure is furthest past (or nearest to) its threshold (the
    verdict's ``score`` against 1 when no threshold is set)."""
    usable = [c for c in candidates if math.isfinite(c[2]) and c[2] > 0.0]
    if not usable:
        return RaisedBy("the per-epoch score", score, 1.0, "")
    check, figure, threshold, unit = max(usable, key=lambda c: c[1] / c[2])
    return RaisedBy(check, figure, threshold, unit)


def _per_epoch(v: Verdict, monitor: EpochMonitor) -> RaisedBy:
    if isinstance(monitor, Chi2GateMonitor):
        return RaisedBy("the innovation gate", v.displacement_error_m, v.epsilon_m, "m")
    if not isinstance(monitor, Monitor):
        return RaisedBy("the per-epoch score", v.score, 1.0, "")
    cal = monitor.detector.calibration
    candidates = [
        ("the displacement check", v.displacement_error_m, cal.displacement_threshold_m, "m"),
        ("the speed check", v.speed_error_mps, cal.speed_threshold_mps, "m/s"),
        ("the standstill check", v.standstill_offset_m, cal.standstill_threshold_m, "m"),
        ("the standstill motion check", v.standstill_motion_m,
         cal.standstill_motion_threshold_m, "m")]
    if monitor.detector.adaptive:
        candidates.append(("the adaptive check's deviation from its mean", v.deviation_m,
                           v.epsilon_m, "m"))
    return _largest(candidates, v.score)


def _horizon(v: Verdict, result: ConsistencyResult | None) -> RaisedBy:
    check = f"the {v.consistency_horizon_s:.0f} s horizon's {v.consistency_test} test"
    fired = None if result is None else next(
        (h for h in result.horizons if h.horizon_s == result.horizon_s), None)
    if result is None or fired is None or not result.score > 0.0:
        return RaisedBy(f"{check}, its figure over its threshold", v.consistency_score, 1.0,
                        "", v.consistency_residual_m)
    if result.test == "z":
        figure, threshold = fired.z, fired.z_threshold
    elif result.test == "along-track":
        figure, threshold = fired.along_z, fired.along_threshold
    else:  # the CUSUM's score is S / h
        figure, threshold = fired.cusum, fired.cusum / result.score
    return RaisedBy(check, figure, threshold, "", fired.residual_m)


def raised_by(v: Verdict, monitor: EpochMonitor) -> RaisedBy:
    """What raised the alarm at its onset verdict ``v``, read from ``monitor`` right after
    it gave ``v`` (its calibration, its horizons' last result)."""
    if v.anomalous and not v.step_held:
        return _per_epoch(v, monitor)
    return _horizon(v, monitor.last_consistency if isinstance(monitor, Monitor) else None)


def _ended(v: Verdict) -> str:
    return v.cleared or f"the per-epoch checks calm again (score {v.score:.2f})"


class AlarmListing:
    """Collects one run's alarms, verdict by verdict: each stretch of verdicts with
    ``alarm`` set is one alarm."""

    def __init__(self, session: str, t0_s: float, monitor: EpochMonitor) -> None:
        self.session = session
        self.t0_s = t0_s
        self.monitor = monitor
        self.alarms: list[CleanAlarm] = []
        self._onset: tuple[Verdict, RaisedBy] | None = None
        self._unverified_t_s: float | None = None
        """When the last alarm went unverified (None: it did not, or that has ended)."""

    def add(self, v: Verdict) -> None:
        """The monitor's next verdict (call right after the monitor gave it)."""
        if self._unverified_t_s is not None and (v.alarm or v.alarm_state is AlarmState.CALM):
            self._end_unverified(v.t_s)
        if v.alarm and self._onset is None:
            self._onset = (v, raised_by(v, self.monitor))
        elif not v.alarm and self._onset is not None:
            self._close(v.t_s, v.t_s - self.t0_s, _ended(v))
            if v.alarm_state is AlarmState.UNVERIFIED:
                self._unverified_t_s = v.t_s

    def close(self, end_t_s: float) -> list[CleanAlarm]:
        """Every alarm of the run, one still raised (or unverified) lasting up to
        ``end_t_s`` (the drive's end, on the verdicts' clock)."""
        if self._unverified_t_s is not None:
            self._end_unverified(end_t_s)
        if self._onset is not None:
            self._close(end_t_s, None, STILL_RAISED)
        return self.alarms

    def _end_unverified(self, end_t_s: float) -> None:
        assert self._unverified_t_s is not None
        self.alarms[-1] = replace(self.alarms[-1],
                                  unverified_s=max(0.0, end_t_s - self._unverified_t_s))
        self._unverified_t_s = None

    def _close(self, end_t_s: float, cleared_s: float | None, ended: str) -> None:
        assert self._onset is not None
        onset, by = self._onset
        self.alarms.append(CleanAlarm(self.session, onset.t_s - self.t0_s, utc_text(onset.t_s),
                                      max(0.0, end_t_s - onset.t_s), onset.alarm_attack.label,
                                      by, cleared_s, ended))
        self._onset = None


def list_alarms(monitor: EpochMonitor, prepared: PreparedDrive,
                bodies: list[NDArray[np.float64] | None],
                fixes: list[GpsFix | None]) -> tuple[list[CleanAlarm], int]:
    """Run ``monitor`` over the clean drive ``prepared`` (``monitor_verdicts``); its alarms
    and how many fixes it judged."""
    listing = AlarmListing(prepared.name, prepared.t0_s, monitor)
    judged = 0
    for _, _, verdict in monitor_verdicts(monitor, prepared, bodies, fixes):
        listing.add(verdict)
        judged += 1
    return listing.close(float(prepared.epoch_t_s[-1]) if prepared.epoch_t_s.size
                         else prepared.t0_s), judged


def alarm_time(alarms: Sequence[CleanAlarm], hours: float) -> dict[str, float | None]:
    """What a user sees of ``alarms`` over ``hours`` of clean driving: the time under
    alarm (s), its fraction of the driving (None without driving) and the longest (s), and
    apart from them the time unverified (s)."""
    under_s = sum(a.duration_s for a in alarms)
    return {"alarm_s": under_s,
            "alarm_fraction": under_s / (3600.0 * hours) if hours > 0 else None,
            "longest_alarm_s": max((a.duration_s for a in alarms), default=0.0),
            "unverified_s": sum(a.unverified_s for a in alarms)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gpsguard_tools.clean_alarms",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("sessions", nargs="+")
    args = parser.parse_args(argv)
    try:
        alarms, hours, sessions = _run(args.sessions)
    except CommandError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return exc.exit_code
    for a in alarms:
        print(a.line())
    seen = alarm_time(alarms, hours)
    fraction = seen["alarm_fraction"]
    print(f"{len(alarms)} alarms on {sessions} clean drives ({hours:.2f} h); longest "
          f"{seen['longest_alarm_s']:.1f} s; {seen['alarm_s']:.1f} s under alarm"
          + ("" if fraction is None else f" ({100 * fraction:.2f} % of the driving)")
          + f"; {seen['unverified_s']:.1f} s unverified")
    return 0


def _run(paths: list[str]) -> tuple[list[CleanAlarm], float, int]:
    """The ``gpsguard`` row's alarms on the clean sessions ``paths``, their hours and count."""
    # evaluate lists its clean runs' alarms with this module: it is imported here, not above
    from gpsguard_tools import evaluate, hdd

    sessions = hdd.list_sessions(paths)
    profile = ",".join(sorted({hdd.read_metadata(s).get("profile", "hdd-like")
                               for s in sessions}))
    setup = evaluate.default_setup(None, None, 1, 0, None, None, evaluate.bundled_profile(profile))
    alarms: list[CleanAlarm] = []
    hours = 0.0
    for i, path in enumerate(sessions):
        result = evaluate.run_task(setup, i, str(path), evaluate.CLEAN)
        alarms += result.clean_alarms[ROW]
        hours += result.clean_hours
    return alarms, hours, len(sessions)


if __name__ == "__main__":
    sys.exit(main())
