"""Drive → epochs: the offline equivalent of what the daemon's input edge does live.

The 100 Hz grid is anchored on the GPS clock: epoch k ends at ``t0 + 0.1·k`` (t0 = the
first GPS fix), and its 10 grid samples sit at the middles of the 10 ms slots before it,
so summing ``v·dt`` over them is the midpoint rule for the displacement between two
fixes. Speed and yaw rate are linearly interpolated onto those times (``core.align``);
a fix is used at an epoch when one lies within 1 ms of it, or interpolated between two
fixes at most ``max_fix_gap_s`` apart (a 100 Hz logger's jittered times); otherwise the
epoch has no fix (a 1 Hz receiver has one every tenth epoch, a tunnel none).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.align import GRID_DT_S, WINDOW_SAMPLES, interpolate_on_grid
from gpsguard.core.epoch import EpochMonitor, replayed, run_epoch
from gpsguard.core.geo import LocalFrame
from gpsguard.core.monitor import GpsFix, Verdict
from gpsguard.core.motion import EpochMotion, FrontEndConfig, MotionFrontEnd
from gpsguard.core.predictor import Predictor
from gpsguard_tools.drive import Drive

EPOCH_S = WINDOW_SAMPLES * GRID_DT_S
KMH_TO_MPS = 1.0 / 3.6
MAX_SENSOR_GAP_S = 0.25
"""A CAN signal silent for longer than this makes its grid samples invalid."""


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
    gps_east_m: NDArray[np.float64]
    gps_north_m: NDArray[np.float64]
    gps_period_s: float
    sensor_speed_mps: NDArray[np.float64]
    """Mean speedometer speed per epoch (NaN where stale)."""

    @property
    def attack_epoch_s(self) -> float:
        """The 'GPS epoch' the attacks step on: 0.1 s, or the receiver period if slower."""
        return max(EPOCH_S, round(self.gps_period_s / EPOCH_S) * EPOCH_S)


def prepare_drive(drive: Drive, front_end: FrontEndConfig | None = None,
                  max_fix_gap_s: float = 0.15) -> PreparedDrive:
    """Cut ``drive`` into epochs and run the CAN front end over them."""
    if drive.gps_t_s.size < 2:
        raise ValueError(f"{drive.name}: needs at least two GPS fixes")
    frame = LocalFrame(float(drive.lat_deg[0]), float(drive.lon_deg[0]))
    east, north = frame.to_east_north(drive.lat_deg, drive.lon_deg)
    t0 = float(drive.gps_t_s[0])
    end = min(drive.speed_t_s[-1], drive.yaw_t_s[-1], drive.gps_t_s[-1])
    n_epochs = int(np.floor((end - t0) / EPOCH_S + 1e-9))
    epoch_t = np.asarray(t0 + EPOCH_S * np.arange(1, n_epochs + 1), dtype=np.float64)
    grid_t = np.asarray(t0 + GRID_DT_S * (np.arange(n_epochs * WINDOW_SAMPLES) + 0.5),
                        dtype=np.float64)
    speed, ok_v = interpolate_on_grid(drive.speed_t_s, drive.speed_kmh * KMH_TO_MPS, grid_t,
                                      MAX_SENSOR_GAP_S)
    yaw, ok_w = interpolate_on_grid(drive.yaw_t_s, -np.radians(drive.yaw_rate_dps_cw), grid_t,
                                    MAX_SENSOR_GAP_S)
    ok: NDArray[np.bool_] = np.asarray((ok_v & ok_w).reshape(n_epochs, WINDOW_SAMPLES).all(axis=1))
    speed_e = speed.reshape(n_epochs, WINDOW_SAMPLES)
    yaw_e = yaw.reshape(n_epochs, WINDOW_SAMPLES)
    fe = MotionFrontEnd(front_end)
    motions: list[EpochMotion | None] = [
        fe.process(speed_e[k], yaw_e[k]) if ok[k] else None for k in range(n_epochs)]
    sensor_speed = np.where(ok, speed_e.mean(axis=1), np.nan)
    period = float(np.median(np.diff(drive.gps_t_s)))
    return PreparedDrive(drive.name, frame, t0, epoch_t, motions, drive.gps_t_s.copy(),
                         east, north, period, sensor_speed)


def epoch_fixes(prepared: PreparedDrive, east_m: NDArray[np.float64],
                north_m: NDArray[np.float64],
                max_fix_gap_s: float = 0.15) -> list[GpsFix | None]:
    """The GPS fix at each epoch's end from a (possibly spoofed) GPS stream."""
    t = prepared.gps_t_s
    tq = prepared.epoch_t_s
    e, ok_e = interpolate_on_grid(t, east_m, tq, max_fix_gap_s)
    n, _ = interpolate_on_grid(t, north_m, tq, max_fix_gap_s)
    nearest = np.clip(np.searchsorted(t, tq), 1, t.size - 1)
    exact = np.minimum(np.abs(t[nearest] - tq), np.abs(t[nearest - 1] - tq)) <= 1e-3
    have = ok_e | exact
    return [GpsFix(float(tq[k]), float(e[k]), float(n[k])) if have[k] else None
            for k in range(tq.size)]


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
