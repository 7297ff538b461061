"""The live pipeline: decoded CAN samples and NMEA epochs in, Verdicts out. Pure logic.

Each GPS epoch is placed on the 0.1 s grid of the receiver's UTC by the rule ``gpsguard
evaluate`` uses (``core.placement``: the epoch nearest to the fix, the grid anchored at the
first fix after each restart), and on the daemon clock (``timebase``). The time since the
previous placed epoch is cut into 0.1 s steps ending at the fix's epoch, and each step's
10 grid samples (at the middles of their 10 ms slots) are taken from the CAN ring buffers.
Every step goes through the same front end, predictor and monitor that ``gpsguard
evaluate`` runs; the fix, moved to its epoch along the GPS's own velocity, is given to the
last step. A receiver slower than 10 Hz therefore gets the predicted displacement summed
over the consecutive windows between its fixes; a faster one is decimated to one fix per
epoch. Fix times off the grid (a receiver at any rate, jittered stamps) are placed too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gpsguard.core.align import GRID_DT_S, WINDOW_SAMPLES
from gpsguard.core.epoch import run_epoch
from gpsguard.core.geo import LocalFrame
from gpsguard.core.monitor import GpsFix, Monitor, Verdict
from gpsguard.core.motion import MotionFrontEnd
from gpsguard.core.placement import STAMP_S, EpochMover, EpochPlacer, Placement, stamp
from gpsguard.core.predictor import Predictor
from gpsguard.nmea import GpsEpoch
from gpsguard.runtime.buffers import SignalBuffer
from gpsguard.runtime.timebase import UtcTracker

STEP_S = WINDOW_SAMPLES * GRID_DT_S
LAST_SAMPLE_BEFORE_FIX_S = 0.5 * GRID_DT_S
"""The last grid sample of an epoch's window sits at the middle of its last 10 ms slot."""
CAN_HOLD_S = 0.02
"""Default ``can.hold_s``: how far past a signal's newest frame its value may be held so an
epoch is judged when it arrives, rather than after the next frame (one 50 Hz period)."""
MAX_STEPS = 30
"""More than 3 s since the previous epoch: the GPS was lost; start again from this fix."""


@dataclass(frozen=True)
class PlacedEpoch:
    epoch: GpsEpoch
    t_s: float
    """The time of the fix's epoch on the daemon clock."""
    utc_s: float
    """The fix's UTC time, unwrapped across midnights."""
    after_link_loss: bool = False
    """The first epoch after the GPS link was lost and reopened: no displacement across the gap."""
    steps: int | None = 1
    """0.1 s steps since the previous epoch: 0 for the first; None for one that is dropped (a
    repeated or out-of-order epoch, or every other one of a receiver faster than 10 Hz)."""
    restart: bool = False
    """A GPS gap or a jump of the receiver's clock before this epoch: one step, from afresh."""
    offset_s: float = 0.0
    """The fix's NMEA stamp minus its epoch's time (``core.placement``)."""

    @property
    def dropped(self) -> bool:
        return self.steps is None


@dataclass(frozen=True)
class EpochResult:
    """What one GPS epoch produced."""

    t_s: float
    """The epoch's time on the daemon clock."""
    verdict: Verdict | None
    can_stale: bool
    standstill: bool = False
    """The car stood still (its speed sensor read 0) over every step since the previous fix."""


class LivePipeline:
    """Owns the CAN buffers, the UTC mapping and the monitor; fed by the daemon's edge."""

    def __init__(self, monitor: Monitor, predictor: Predictor, speed_stale_s: float,
                 yaw_stale_s: float, gps_latency_s: float = 0.0,
                 can_hold_s: float = CAN_HOLD_S) -> None:
        self.monitor = monitor
        self.predictor = predictor
        self.front_end = MotionFrontEnd()
        self.speed = SignalBuffer(speed_stale_s)
        self.yaw_rate = SignalBuffer(yaw_stale_s)
        self.gps_latency_s = gps_latency_s
        self.can_hold_s = can_hold_s
        self.utc = UtcTracker()
        self.frame: LocalFrame | None = None
        self.placer = EpochPlacer(restart_after_steps=MAX_STEPS)
        self.mover = EpochMover()
        self.judged_fixes = 0
        """Epochs with a fix that got a verdict: what ``gpsguard evaluate`` counts as judged."""

    @property
    def dropped_epochs(self) -> int:
        """Epochs repeated or out of order (``core.placement.Drop``)."""
        return self.placer.counts.repeated + self.placer.counts.out_of_order

    @property
    def decimated_epochs(self) -> int:
        """Epochs of a receiver faster than the grid, one fix per epoch kept."""
        return self.placer.counts.decimated

    @property
    def utc_jumps(self) -> int:
        """Epochs whose UTC was more than MAX_STEPS steps behind the previous one's."""
        return self.placer.counts.jumps_back

    def on_speed(self, t_s: float, speed_mps: float) -> None:
        self.speed.append(t_s, speed_mps)

    def on_yaw_rate(self, t_s: float, yaw_rate_rps_left: float) -> None:
        self.yaw_rate.append(t_s, yaw_rate_rps_left)

    def place(self, epoch: GpsEpoch, after_link_loss: bool = False) -> PlacedEpoch:
        """Put an epoch on the grid and the daemon clock (call once, when it arrives). The
        steps come from the receiver's own clock (exact); the mapping onto the daemon clock
        only places the CAN window, so a late delivery never stretches it."""
        t_fix = self.utc.map(epoch.utc_time_s, epoch.receive_s) - self.gps_latency_s
        utc_s = self.utc.utc_s
        placement = self.placer.place(utc_s)
        # placed by its NMEA stamp; a time finer than the stamp (a test's, a tool's) still
        # puts the CAN window's end on the epoch itself
        after_epoch_s = utc_s - stamp(utc_s) * STAMP_S + placement.offset_s
        return PlacedEpoch(epoch, t_fix - (after_epoch_s if placement.placed else 0.0),
                           utc_s, after_link_loss, _steps(placement),
                           placement.restart, placement.offset_s)

    def can_ready(self, placed: PlacedEpoch) -> bool:
        """Can the epoch be judged now? Yes once each CAN signal's newest frame is at most
        ``can_hold_s`` older than the epoch's last grid sample (its value is held that far);
        otherwise the frames still to come are needed (they travel another path)."""
        due = placed.t_s - LAST_SAMPLE_BEFORE_FIX_S - self.can_hold_s
        newest = [b.newest_s for b in (self.speed, self.yaw_rate)]
        return all(t is not None and t >= due for t in newest)

    def on_gps(self, epoch: GpsEpoch) -> EpochResult | None:
        """Place and process one NMEA epoch at once (see ``place`` and ``process``)."""
        return self.process(self.place(epoch))

    def process(self, placed: PlacedEpoch) -> EpochResult | None:
        """Process one placed epoch, in the order they were placed; None when it is dropped."""
        epoch, t_fix, steps = placed.epoch, placed.t_s, placed.steps
        if placed.after_link_loss:
            # whatever the receiver says next, it is not compared with a fix from before the gap
            self.monitor.restart_gps()
            self.mover.forget()
        fix = self._fix(epoch, t_fix, placed)
        if steps is None:
            return None
        if steps == 0:
            return EpochResult(t_fix, None, False)
        if placed.restart:
            self.monitor.sensors_lost()
        result = self._run_steps(t_fix - steps * STEP_S, t_fix, steps, fix)
        self.judged_fixes += result.verdict is not None
        return result

    def _run_steps(self, start: float, end: float, steps: int, fix: GpsFix | None) -> EpochResult:
        step = (end - start) / steps
        verdict = None
        stale = False
        still = True
        for j in range(steps):
            t0 = start + j * step
            grid = [t0 + (i + 0.5) * (step / WINDOW_SAMPLES) for i in range(WINDOW_SAMPLES)]
            speed, ok_v = self.speed.sample(grid)
            yaw, ok_w = self.yaw_rate.sample(grid)
            fresh = bool(ok_v.all() and ok_w.all())
            stale = stale or not fresh
            motion = self.front_end.process(speed, yaw) if fresh else None
            still = still and motion is not None and motion.stationary
            verdict = run_epoch(self.monitor, motion, self.predictor.predict_body,
                                fix if j == steps - 1 else None)
        return EpochResult(end, verdict, stale, still)

    def _fix(self, epoch: GpsEpoch, t_fix: float, placed: PlacedEpoch) -> GpsFix | None:
        if not epoch.valid or epoch.lat_deg is None or epoch.lon_deg is None:
            return None
        if self.frame is None or _far(self.frame, epoch.lat_deg, epoch.lon_deg):
            self.frame = LocalFrame(epoch.lat_deg, epoch.lon_deg)
            self.monitor.restart_gps()  # a new frame: no displacement across it
            self.mover.forget()
        east, north = self.frame.point_to_east_north(epoch.lat_deg, epoch.lon_deg)
        if not placed.dropped:
            east, north = self.mover.at_epoch(placed.utc_s, placed.offset_s, east, north)
        # speed is derived from the fixes, as in calibration (HDD has no Doppler speed)
        return GpsFix(t_fix, east, north)


def _steps(placement: Placement) -> int | None:
    """``PlacedEpoch.steps`` of a placement: one step from afresh after a restart."""
    if not placement.placed:
        return None
    return 1 if placement.restart else placement.steps


def _far(frame: LocalFrame, lat_deg: float, lon_deg: float) -> bool:
    return (abs(lat_deg - frame.origin_lat_deg) > 0.5
            or abs(math.remainder(lon_deg - frame.origin_lon_deg, 360.0)) > 0.5)
