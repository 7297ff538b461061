"""Every alarm the bundled ``gpsguard`` monitor raises on clean drives, and how it ended.

    python -m gpsguard_tools.clean_alarms SESSIONS...

Per alarm: the session, its onset and duration (s), its type, the check that raised it
(the per-epoch checks, or a consistency horizon's test) and how it ended (the clear
reason, the alarm state it left for, or the drive's end); then the total time under alarm
against the clean driving time. A clean drive has no attack, so every alarm is false.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

from gpsguard.core.monitor import Verdict
from gpsguard_tools import hdd
from gpsguard_tools.evaluate import Rows, _session, bundled_profile, default_setup
from gpsguard_tools.prepare import epoch_fixes, monitor_verdicts

ROW = "gpsguard"


@dataclass(frozen=True)
class CleanAlarm:
    session: str
    onset_s: float
    duration_s: float
    attack: str
    raised_by: str
    ended: str


def _ended(v: Verdict | None) -> str:
    if v is None:
        return "drive ended"
    return v.cleared or f"{v.alarm_state.value}: {v.alarm_reason}"


def session_alarms(name: str, verdicts: list[Verdict], t0_s: float) -> list[CleanAlarm]:
    """The alarms of one run: each stretch of verdicts with ``alarm`` set (onsets from
    ``t0_s``)."""
    out: list[CleanAlarm] = []
    onset: Verdict | None = None
    for v in verdicts:
        if v.alarm and onset is None:
            onset = v
        elif not v.alarm and onset is not None:
            out.append(CleanAlarm(name, onset.t_s - t0_s, v.t_s - onset.t_s,
                                  onset.alarm_attack.label, onset.alarm_reason, _ended(v)))
            onset = None
    if onset is not None:
        out.append(CleanAlarm(name, onset.t_s - t0_s, verdicts[-1].t_s - onset.t_s,
                              onset.alarm_attack.label, onset.alarm_reason, _ended(None)))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gpsguard_tools.clean_alarms",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("sessions", nargs="+")
    args = parser.parse_args(argv)
    sessions = hdd.list_sessions(args.sessions)
    profile = ",".join(sorted({hdd.read_metadata(s).get("profile", "hdd-like")
                               for s in sessions}))
    rows = Rows(default_setup(None, None, 1, 0, None, None, bundled_profile(profile)))
    predictor, factory = rows.build()[ROW]
    alarms: list[CleanAlarm] = []
    driven_s = 0.0
    for path in sessions:
        prepared, bodies = _session(str(path), rows)
        fixes = epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m)
        verdicts = [v for _, _, v in monitor_verdicts(factory(), prepared, bodies[predictor],
                                                      fixes)]
        driven_s += float(prepared.epoch_t_s[-1] - prepared.t0_s)
        alarms += session_alarms(prepared.name, verdicts, prepared.t0_s)
    for a in alarms:
        print(f"{a.session}  onset {a.onset_s:7.1f} s  {a.duration_s:6.1f} s  {a.attack:12s} "
              f"raised by {a.raised_by}; ended: {a.ended}")
    under_s = sum(a.duration_s for a in alarms)
    longest = max((a.duration_s for a in alarms), default=0.0)
    print(f"{len(alarms)} alarms on {len(sessions)} clean drives; longest {longest:.1f} s; "
          f"{under_s:.1f} s of {driven_s:.0f} s under alarm ({100 * under_s / driven_s:.2f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
