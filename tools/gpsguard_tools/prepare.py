"""Drive → epochs: the offline equivalent of what the daemon's input edge does live.

The 100 Hz grid is anchored on the GPS clock: epoch k ends at ``t0 + 0.1·k`` (t0 = the
first GPS fix's time as NMEA stamps it, to 10 ms), and its 10 grid samples sit at the
middles of the 10 ms slots before it, so summing ``v·dt`` over them is the midpoint rule
for the displacement between two fixes. Speed and yaw rate are linearly interpolated onto
those times (``core.align``). Each fix is placed on its epoch by the daemon's rule
(``core.placement``: the epoch nearest to its 10 ms stamp, its position moved there along
the GPS's own velocity; repeated, out-of-order and surplus fixes dropped and counted); an
epoch without a fix has none (a 1 Hz receiver has one every tenth epoch, a tunnel none).
Unlike the daemon, the grid is never anchored afresh after a GPS gap: one grid for the
whole drive.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.align import GRID_DT_S, WINDOW_SAMPLES, interpolate_on_grid
from gpsguard.core.epoch import EpochMonitor, replayed, run_epoch
from gpsguard.core.geo import LocalFrame
from gpsguard.core.monitor import GpsFix, Verdict
from gpsguard.core.motion import EpochMotion, FrontEndConfig, MotionFrontEnd
from gpsguard.core.placement import (
    AS_IS_S,
    Drop,
    EpochMover,
    EpochPlacer,
    PlacementCounts,
    stamp_time_s,
)
from gpsguard.core.predictor import Predictor
from gpsguard.core.quantum import PositionQuantum
from gpsguard.errors import BadInputError
from gpsguard.quantization import fixes_quantum
from gpsguard_tools.drive import Drive

EPOCH_S = WINDOW_SAMPLES * GRID_DT_S
KMH_TO_MPS = 1.0 / 3.6
MAX_SENSOR_GAP_S = 0.25
"""A CAN signal silent for longer than this makes its grid samples invalid..."""
POLLED_GAP_FACTOR = 1.5
"""...or, for a stream sampled slower than that (a logger polling every 140-440 ms), for
longer than this many times its 99th-percentile interval (``sensor_gap_s``)."""


@dataclass
class PreparedDrive:
    """A drive cut into 0.1 s epochs, with everything that does not depend on the GPS."""

    name: str
    frame: LocalFrame
    t0_s: float
    epoch_t_s: NDArray[np.float64]
    motions: list[EpochMotion | None]
    """Per epoch; None where a CAN signal was stale (that epoch is skipped)."""
    gps_t_s: NDArray[np.float64]
    """The fixes in arrival order, without the repeated and out-of-order ones (increasing)."""
    gps_east_m: NDArray[np.float64]
    gps_north_m: NDArray[np.float64]
    gps_period_s: float
    sensor_speed_mps: NDArray[np.float64]
    """Mean speedometer speed per epoch (NaN where stale)."""
    fix_epoch: NDArray[np.int_]
    """Per fix of ``gps_t_s``: its epoch (0 = the anchor, k = ``epoch_t_s[k - 1]``), or -1
    where it was decimated."""
    fix_offset_s: NDArray[np.float64]
    """Per fix: its time minus its epoch's."""
    placement: PlacementCounts
    """What placing did with every fix read."""
    quantum: PositionQuantum | None = None
    """The grid the fixes' positions sit on, as the error model carries it
    (``gpsguard.quantization.fixes_quantum``; None: none)."""

    @property
    def attack_epoch_s(self) -> float:
        """The 'GPS epoch' the attacks step on: 0.1 s, or the receiver period if slower."""
        return max(EPOCH_S, round(self.gps_period_s / EPOCH_S) * EPOCH_S)


def prepare_drive(drive: Drive, front_end: FrontEndConfig | None = None) -> PreparedDrive:
    """Cut ``drive`` into epochs, place its fixes on them and run the CAN front end."""
    if drive.gps_t_s.size < 2:
        raise BadInputError(f"{drive.name}: needs at least two GPS fixes, has "
                            f"{drive.gps_t_s.size}")
    kept, fix_epoch, fix_offset, counts = place_fixes(drive.gps_t_s)
    gps_t = np.asarray(drive.gps_t_s[kept], dtype=np.float64)
    frame = LocalFrame(float(drive.lat_deg[0]), float(drive.lon_deg[0]))
    east, north = frame.to_east_north(drive.lat_deg[kept], drive.lon_deg[kept])
    t0 = stamp_time_s(float(drive.gps_t_s[0]))  # the grid's anchor, as the daemon reads it
    end = min(drive.speed_t_s[-1], drive.yaw_t_s[-1], gps_t[-1])
    n_epochs = int(np.floor((end - t0) / EPOCH_S + 1e-9))
    if fix_offset[-1] < -AS_IS_S and drive.speed_t_s[-1] > gps_t[-1] < drive.yaw_t_s[-1]:
        n_epochs = max(n_epochs, int(fix_epoch.max()))  # a last fix early for its epoch
    if n_epochs < 1 or gps_t.size < 2:
        raise BadInputError(f"{drive.name}: the GPS and the sensors share no 0.1 s epoch "
                            f"(GPS from {t0:.3f} s, sensors end at {end:.3f} s)")
    epoch_t = np.asarray(t0 + EPOCH_S * np.arange(1, n_epochs + 1), dtype=np.float64)
    grid_t = np.asarray(t0 + GRID_DT_S * (np.arange(n_epochs * WINDOW_SAMPLES) + 0.5),
                        dtype=np.float64)
    speed, ok_v = interpolate_on_grid(drive.speed_t_s, drive.speed_kmh * KMH_TO_MPS, grid_t,
                                      sensor_gap_s(drive.speed_t_s))
    yaw, ok_w = interpolate_on_grid(drive.yaw_t_s, -np.radians(drive.yaw_rate_dps_cw), grid_t,
                                    sensor_gap_s(drive.yaw_t_s))
    ok: NDArray[np.bool_] = np.asarray((ok_v & ok_w).reshape(n_epochs, WINDOW_SAMPLES).all(axis=1))
    speed_e = speed.reshape(n_epochs, WINDOW_SAMPLES)
    yaw_e = yaw.reshape(n_epochs, WINDOW_SAMPLES)
    fe = MotionFrontEnd(front_end)
    motions: list[EpochMotion | None] = [
        fe.process(speed_e[k], yaw_e[k]) if ok[k] else None for k in range(n_epochs)]
    sensor_speed = np.where(ok, speed_e.mean(axis=1), np.nan)
    period = float(np.median(np.diff(gps_t)))
    _, quantum = fixes_quantum(drive.lat_deg[kept], drive.lon_deg[kept], gps_t)
    return PreparedDrive(drive.name, frame, t0, epoch_t, motions, gps_t, east, north, period,
                         sensor_speed, fix_epoch, fix_offset, counts, quantum)


def sensor_gap_s(t_s: NDArray[np.float64]) -> float:
    """How long a signal sampled at ``t_s`` may be silent before its grid samples are
    invalid: ``MAX_SENSOR_GAP_S``, or longer for a stream whose own interval is (the daemon
    has ``can.speed.stale_after_s`` and ``can.yaw_rate.stale_after_s`` for such a logger)."""
    if t_s.size < 2:
        return MAX_SENSOR_GAP_S
    return max(MAX_SENSOR_GAP_S, POLLED_GAP_FACTOR * float(np.percentile(np.diff(t_s), 99)))


def place_fixes(gps_t_s: NDArray[np.float64]) -> tuple[NDArray[np.bool_], NDArray[np.int_],
                                                        NDArray[np.float64], PlacementCounts]:
    """Place fix times (in arrival order) on the grid anchored at the first: which fixes are
    kept (not repeated or out of order), the kept ones' epochs (-1: decimated) and offsets
    (``PreparedDrive.fix_epoch``, ``fix_offset_s``), and the counts."""
    placer = EpochPlacer()
    placements = [placer.place(t) for t in np.asarray(gps_t_s, dtype=np.float64).tolist()]
    kept = np.array([p.placed or p.drop is Drop.DECIMATED for p in placements], dtype=bool)
    used = [p for p in placements if p.placed or p.drop is Drop.DECIMATED]
    epochs = np.array([p.epoch if p.placed else -1 for p in used], dtype=int)
    offsets = np.array([p.offset_s for p in used], dtype=np.float64)
    return kept, epochs, offsets, placer.counts


def epoch_fixes(prepared: PreparedDrive, east_m: NDArray[np.float64],
                north_m: NDArray[np.float64]) -> list[GpsFix | None]:
    """The GPS fix at each epoch's end from a (possibly spoofed) GPS stream: ``east_m``,
    ``north_m`` per fix of ``prepared.gps_t_s``, each placed fix moved to its epoch as the
    daemon moves it (``core.placement.EpochMover``)."""
    tq = prepared.epoch_t_s
    fixes: list[GpsFix | None] = [None] * tq.size
    mover = EpochMover()
    t, offset = prepared.gps_t_s.tolist(), prepared.fix_offset_s.tolist()
    e, n = np.asarray(east_m).tolist(), np.asarray(north_m).tolist()
    for i in np.flatnonzero(prepared.fix_epoch >= 0).tolist():
        at = mover.at_epoch(t[i], offset[i], e[i], n[i])
        k = int(prepared.fix_epoch[i])
        if 1 <= k <= tq.size:
            fixes[k - 1] = GpsFix(float(tq[k - 1]), *at)
    return fixes


MIN_JUDGED_FIXES = 2
"""Fewer judged fixes than this and a session is refused (calibration needs two)."""


@dataclass(frozen=True)
class FixCounts:
    """One session's fixes: read, placed on an epoch, dropped by reason, and judged (an
    epoch with a fix that got a verdict, an error compared)."""

    session: str
    read: int
    placed: int
    dropped: dict[str, int]
    judged: int
    without_sensors: int
    """Placed fixes whose epoch had no CAN data (stale, or outside the sensors' span)."""

    @property
    def judgeable(self) -> int:
        """The fixes read less the decimated ones (a receiver faster than 10 Hz gives one
        fix per epoch by design)."""
        return self.read - self.dropped.get(Drop.DECIMATED.value, 0)

    def summary(self, judged_what: str = "judged") -> str:
        drops = ", ".join(f"{n} {reason}" for reason, n in self.dropped.items() if n)
        return (f"{self.session}: {self.read} fixes read, {self.placed} placed on epochs"
                f" (dropped: {drops or 'none'}), {self.judged} {judged_what}")

    def refusal(self, judged_what: str = "judged") -> str | None:
        """Why this session yields too few to judge, or None."""
        if self.judged >= MIN_JUDGED_FIXES and 2 * self.judged >= self.judgeable:
            return None
        why = []
        lost = self.dropped.get(Drop.REPEATED.value, 0) + self.dropped.get(
            Drop.OUT_OF_ORDER.value, 0)
        if lost:
            why.append(f"{lost} repeated or out of order")
        if self.without_sensors:
            why.append(f"{self.without_sensors} on epochs without speed and yaw rate")
        limit = ("fewer than the minimum of " f"{MIN_JUDGED_FIXES}"
                 if self.judged < MIN_JUDGED_FIXES else "under half")
        return (f"{self.session}: only {self.judged} of {self.judgeable} fixes {judged_what}"
                f" ({limit}){': ' + ', '.join(why) if why else ''}")


def fix_counts(prepared: PreparedDrive, judged: int) -> FixCounts:
    """``FixCounts`` of ``prepared`` with ``judged`` fixes judged."""
    epochs = prepared.fix_epoch[prepared.fix_epoch >= 1]
    with_sensors = sum(1 for k in epochs.tolist() if k <= len(prepared.motions)
                       and prepared.motions[k - 1] is not None)
    counts = prepared.placement
    return FixCounts(prepared.name, counts.read, counts.placed, counts.dropped(), judged,
                     counts.placed - 1 - with_sensors)


def refuse_sessions(counts: Sequence[FixCounts], judged_what: str = "judged") -> None:
    """Raise ``BadInputError`` (one line, exit 65) naming the first session that yields too
    few fixes to judge."""
    refused = [r for c in counts if (r := c.refusal(judged_what)) is not None]
    if refused:
        more = f" (and {len(refused) - 1} more sessions)" if len(refused) > 1 else ""
        raise BadInputError(f"session {refused[0]}{more}")


def predict_bodies(prepared: PreparedDrive,
                   predictor: Predictor) -> list[NDArray[np.float64] | None]:
    """Body-frame window displacements per epoch, predicted in one batch."""
    present = [m for m in prepared.motions if m is not None]
    if not present:
        return [None] * len(prepared.motions)
    out = predictor.predict_body(np.concatenate([m.features for m in present]))
    result: list[NDArray[np.float64] | None] = []
    row = 0
    for m in prepared.motions:
        if m is None:
            result.append(None)
            continue
        result.append(out[row:row + m.n_windows])
        row += m.n_windows
    return result


@dataclass
class RunResult:
    """Per-epoch outputs of one monitor run over a prepared drive."""

    decided: NDArray[np.bool_]
    flagged: NDArray[np.bool_]
    """The per-epoch verdict (the paper's sense: this epoch's displacement is spoofed)."""
    alarmed: NDArray[np.bool_]
    """The alarm the monitor raises: the per-epoch verdict or a latched alarm."""
    score: NDArray[np.float64]
    attack: NDArray[np.int8]


def monitor_verdicts(monitor: EpochMonitor, prepared: PreparedDrive,
                     bodies: list[NDArray[np.float64] | None],
                     fixes: list[GpsFix | None]) -> Iterator[tuple[int, EpochMotion, Verdict]]:
    """Feed every epoch to ``monitor`` (``run_epoch``, with the drive's batch prediction
    ``bodies``); yields (epoch index, motion, verdict) per verdict."""
    if len(bodies) != len(prepared.motions):
        raise ValueError(f"{prepared.name}: {len(bodies)} predictions for "
                         f"{len(prepared.motions)} epochs")
    predict_body = replayed(bodies)
    for k, (motion, fix) in enumerate(zip(prepared.motions, fixes, strict=True)):
        verdict = run_epoch(monitor, motion, predict_body, fix)
        if verdict is not None and motion is not None:
            yield k, motion, verdict


def run_monitor(monitor: EpochMonitor, prepared: PreparedDrive,
                bodies: list[NDArray[np.float64] | None],
                fixes: list[GpsFix | None]) -> RunResult:
    """Feed every epoch to ``monitor`` and collect its verdicts."""
    n = len(fixes)
    decided = np.zeros(n, dtype=bool)
    flagged = np.zeros(n, dtype=bool)
    alarmed = np.zeros(n, dtype=bool)
    score = np.zeros(n)
    attack = np.zeros(n, dtype=np.int8)
    for k, _, verdict in monitor_verdicts(monitor, prepared, bodies, fixes):
        decided[k] = True
        flagged[k] = verdict.anomalous
        alarmed[k] = verdict.alarm
        score[k] = verdict.score
        attack[k] = int(verdict.attack)
    return RunResult(decided, flagged, alarmed, score, attack)
