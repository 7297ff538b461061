"""What the daemon writes for engineers: one fault-log record per onset and clear, samples
during an event, and a freeze frame of raw CAN and NMEA around each onset."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import can

from gpsguard.config import Config
from gpsguard.core.detector import AttackType
from gpsguard.core.monitor import Monitor, Verdict
from gpsguard.faultlog import FaultLog, FreezeFrame, can_mapping, file_identity, utc_iso
from gpsguard.runtime.events import CALM_AGAIN, Event

SAMPLE_PERIOD_S = 0.1


class Recorder(Protocol):
    """The fault log side of the daemon (``gpsguard.faultlog``), as the loop uses it."""

    def on_can(self, msg: can.Message, t_s: float) -> None: ...

    def on_nmea(self, lines: tuple[str, ...], t_s: float) -> None: ...

    def onset(self, event: Event, verdict: Verdict, context: dict[str, Any]) -> None: ...

    def clear(self, event: Event, verdict: Verdict, context: dict[str, Any]) -> None: ...

    def sample(self, event: Event, verdict: Verdict) -> None: ...

    def poll(self, now_s: float) -> None: ...

    def close(self) -> None: ...

    @property
    def lost(self) -> int:
        """Records and freeze frames that could not be written so far (disk full)."""
        ...


class FaultRecorder:
    def __init__(self, config: Config, model_identity: str, calibration_path: Path,
                 monitor: Monitor, wall_clock: Callable[[], float],
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.wall_clock = wall_clock
        self.monitor = monitor
        self.log = FaultLog(Path(config.log.dir), config.log.max_bytes, config.log.backups,
                            monotonic)
        self.freeze = FreezeFrame(Path(config.log.dir), config.log.freeze_frame_s)
        self.identity = {"model_identity": model_identity,
                         "calibration": file_identity(calibration_path)}
        self.mapping = can_mapping(config.can)
        self._last_sample_s = -math.inf

    @property
    def lost(self) -> int:
        """Fault-log records and freeze frames that could not be written (STATUS LOG_LOST)."""
        return self.log.lost + self.freeze.lost

    def on_can(self, msg: can.Message, t_s: float) -> None:
        self.freeze.add_can(msg, t_s)

    def on_nmea(self, lines: tuple[str, ...], t_s: float) -> None:
        for line in lines:
            self.freeze.add_nmea(line, t_s)

    def onset(self, event: Event, verdict: Verdict, context: dict[str, Any]) -> None:
        paths = self.freeze.trigger(event.event_id, verdict.t_s)
        self.log.write({**self._common("onset", event, verdict, context),
                        "freeze_frame": paths})

    def clear(self, event: Event, verdict: Verdict, context: dict[str, Any]) -> None:
        self.log.write({**self._common("clear", event, verdict, context),
                        "duration_s": verdict.t_s - event.onset_s, "epochs": event.epochs,
                        "max_score": event.max_score,
                        "cleared_because": event.clear_reason or CALM_AGAIN})

    def sample(self, event: Event, verdict: Verdict) -> None:
        if verdict.t_s - self._last_sample_s < SAMPLE_PERIOD_S - 1e-6:
            return
        self._last_sample_s = verdict.t_s
        cal = self.monitor.detector.calibration
        self.log.write({"kind": "sample", "event_id": event.event_id, "monotonic_s": verdict.t_s,
                        "displacement_error_m": verdict.displacement_error_m,
                        "threshold_m": cal.displacement_threshold_m,
                        "epsilon_m": verdict.epsilon_m,
                        "adaptive_mu_m": self.monitor.detector.dbscan.mu,
                        "score": verdict.score, "anomalous": verdict.anomalous,
                        "latched": verdict.latched is not AttackType.NONE,
                        "alarm_state": verdict.alarm_state.value,
                        "consistency_score": verdict.consistency_score,
                        "consistency_residual_m": verdict.consistency_residual_m})

    def poll(self, now_s: float) -> None:
        self.freeze.poll(now_s)

    def close(self) -> None:
        self.freeze.close()

    def _common(self, kind: str, event: Event, verdict: Verdict,
                context: dict[str, Any]) -> dict[str, Any]:
        cal = self.monitor.detector.calibration
        gps = context.get("gps")
        n, mu, sigma = self.monitor.detector.dbscan.state()
        return {
            "event_id": event.event_id, "kind": kind, "monotonic_s": verdict.t_s,
            "time_utc": utc_iso(self.wall_clock()),
            "attack_type": event.attack.label, "score": verdict.score,
            "displacement_error_m": verdict.displacement_error_m,
            "speed_error_mps": verdict.speed_error_mps, "epsilon_m": verdict.epsilon_m,
            "thresholds": {"displacement_m": cal.displacement_threshold_m,
                           "speed_mps": cal.speed_threshold_mps,
                           "standstill_m": cal.standstill_threshold_m,
                           "standstill_motion_m": cal.standstill_motion_threshold_m},
            "adaptive": {"n": n, "mu_m": mu, "sigma_m": sigma},
            "gps_fix": None if gps is None else {
                "utc_time_s": gps.utc_time_s, "lat_deg": gps.lat_deg, "lon_deg": gps.lon_deg,
                "speed_mps": gps.speed_mps, "valid": gps.valid},
            "gps_displacement_en_m": list(verdict.gps_en),
            "predicted_displacement_en_m": list(verdict.predicted_en),
            "sensor_speed_mps": verdict.sensor_speed_mps, "gps_speed_mps": verdict.gps_speed_mps,
            "heading_known": verdict.heading_known, "can": self.mapping,
            "latched": verdict.latched is not AttackType.NONE,
            "alarm_state": verdict.alarm_state.value,
            "consistency": {"score": verdict.consistency_score,
                            "residual_m": verdict.consistency_residual_m,
                            "horizon_s": verdict.consistency_horizon_s,
                            "test": verdict.consistency_test},
            **self.identity,
        }
