"""Building a Daemon from a Config: the one place that wires the parts together.

``gpsguard run`` opens the real CAN bus and calls this; ``gpsguard demo`` and the integration
tests pass a virtual bus and a scaled clock. The GPS (a serial port, or gpsd) is opened by the
daemon's GPS source, which keeps reopening it while it is missing.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from functools import partial
from pathlib import Path

import can

from gpsguard.config import Config
from gpsguard.core.build import build_monitor
from gpsguard.core.monitor import Monitor
from gpsguard.core.predictor import MlpPredictor
from gpsguard.core.quantum import PositionQuantum
from gpsguard.faultlog import new_event_id
from gpsguard.frames import FrameCodec
from gpsguard.runtime.auto_profile import AutoProfile, DetectorParts
from gpsguard.runtime.can_input import CanDecoder, SignalSpec
from gpsguard.runtime.clock import Clock
from gpsguard.runtime.gps_source import GPSD_SILENT_PERIODS, GpsdLink, GpsLink, GpsSource, SerialLink
from gpsguard.runtime.notify import SystemdNotifier
from gpsguard.runtime.pipeline import LivePipeline
from gpsguard.runtime.quantum_watch import QuantumWatch
from gpsguard.runtime.recorder import FaultRecorder
from gpsguard.runtime.scheduler import Schedule
from gpsguard.runtime.service import Daemon
from gpsguard.runtime.state import StateStore


def input_decoder(config: Config) -> CanDecoder:
    speed = SignalSpec(config.can.speed.message, config.can.speed.signal, config.can.speed.unit)
    yaw = SignalSpec(config.can.yaw_rate.message, config.can.yaw_rate.signal,
                     config.can.yaw_rate.unit, config.can.yaw_rate.positive)
    return CanDecoder(config.loaded.dbc, speed, yaw)


def detector_parts(config: Config) -> tuple[MlpPredictor, Monitor, Path]:
    """The model, the monitor for ``detector.mode`` and the calibration file, from what
    ``load_config`` loaded (with ``auto``: the fallback profile's, used until one is chosen)."""
    parts = profile_parts(config, config.loaded.initial)
    return parts.model, parts.monitor, parts.calibration_path


def profile_parts(config: Config, profile: str,
                  quantum: PositionQuantum | None = None) -> DetectorParts:
    """One loaded profile's detector, with a fresh monitor for ``detector.mode`` (with the
    receiver's position grid ``quantum`` in its error model)."""
    files = config.loaded.detectors[profile]
    mode = "paper" if config.detector.mode == "paper" else "gpsguard"
    monitor = build_monitor(files.calibration, mode, files.consistency, quantum)
    return DetectorParts(profile, files.model, monitor, files.calibration_path,
                         files.calibration_sha256)


def state_identity(config: Config, parts: DetectorParts) -> dict[str, str]:
    """What a saved adaptive state must match to be restored: the model, calibration, mode."""
    return {"model_identity": parts.model.identity, "calibration_sha256": parts.calibration_sha256,
            "mode": config.detector.mode}


def auto_profile(config: Config, pipeline: LivePipeline, recorder: FaultRecorder,
                 store: StateStore) -> AutoProfile | None:
    """With ``detector.profile = "auto"``: every loaded profile's detector, and what choosing
    one changes (the pipeline's monitor and predictor, the fault log's and the state file's
    identity); None for a configured profile."""
    if not config.detector.auto:
        return None

    def use(parts: DetectorParts) -> None:
        pipeline.monitor, pipeline.predictor = parts.monitor, parts.model
        recorder.monitor = parts.monitor
        recorder.identity = {"model_identity": parts.model.identity,
                             "calibration": {"path": str(parts.calibration_path),
                                             "sha256": parts.calibration_sha256}}
        store.identity = state_identity(config, parts)

    return AutoProfile({p: profile_parts(config, p) for p in config.loaded.detectors}, use)


def quantum_watch(config: Config, pipeline: LivePipeline, recorder: FaultRecorder,
                  auto: AutoProfile | None) -> QuantumWatch:
    """The grid watch, and what carrying a grid changes: the detector in use (and with
    ``auto``, every profile's, so the one chosen later carries it too)."""

    def carry(quantum: PositionQuantum) -> None:
        if auto is not None:
            auto.parts = {p: profile_parts(config, p, quantum) for p in auto.parts}
            if auto.choice is not None:
                auto.use(auto.parts[auto.choice.profile])
            return
        parts = profile_parts(config, config.loaded.initial, quantum)
        pipeline.monitor = recorder.monitor = parts.monitor

    return QuantumWatch(carry)


def open_bus(config: Config, decoder: CanDecoder) -> can.BusABC:
    """The bus from our config only (``ignore_config``), filtered to the input ids."""
    return can.Bus(can_filters=decoder.filters(), **config.can.bus_kwargs())


def gps_source(config: Config, clock: Clock) -> GpsSource:
    """The configured GPS input: gpsd (``gps.source``) or the serial port (``gps.port``)."""
    gps = config.gps
    opener: Callable[[], GpsLink]
    if gps.gpsd is not None:
        opener = partial(GpsdLink, gps.gpsd.host, gps.gpsd.port)
        return GpsSource(gps.source_name, opener, clock,
                         silent_after_s=gps.stale_after_s * GPSD_SILENT_PERIODS)
    opener = partial(SerialLink, gps.port, gps.baud)
    return GpsSource(gps.source_name, opener, clock)


def build_daemon(config: Config, bus: can.BusABC, clock: Clock, watchdog_usec: str | None = None,
                 notify_socket: str | None = None, gps: GpsSource | None = None) -> Daemon:
    """The daemon for ``config`` on ``bus`` (reopened with ``open_bus`` after a receive error);
    ``gps`` defaults to the configured source (``gps_source``)."""
    decoder = input_decoder(config)
    parts = profile_parts(config, config.loaded.initial)
    pipeline = LivePipeline(parts.monitor, parts.model, config.can.speed.stale_after_s,
                            config.can.yaw_rate.stale_after_s, config.gps.latency_s,
                            config.can.hold_s)
    codec = FrameCodec(None, config.output.alert_id, config.output.status_id)
    recorder = FaultRecorder(config, parts.model.identity, parts.calibration_path, parts.monitor,
                             clock.wall, clock.monotonic)
    watchdog_s = int(watchdog_usec) / 1e6 / 2.0 if watchdog_usec else None
    schedule = Schedule(alert_period_s=1.0 / config.output.alert_rate_hz,
                        watchdog_period_s=watchdog_s,
                        state_period_s=config.state.save_interval_s)
    store = StateStore(config.state.dir, state_identity(config, parts))
    gps = gps if gps is not None else gps_source(config, clock)
    auto = auto_profile(config, pipeline, recorder, store)
    return Daemon(bus, gps, pipeline, decoder, codec, recorder, clock,
                  SystemdNotifier(notify_socket), config.gps.stale_after_s, schedule,
                  lambda: new_event_id(clock.wall()), store, lambda: open_bus(config, decoder),
                  auto, quantum_watch(config, pipeline, recorder, auto))


def systemd_environment() -> tuple[str | None, str | None]:
    """(WATCHDOG_USEC, NOTIFY_SOCKET): read once, at the edge, by ``gpsguard run``."""
    return os.environ.get("WATCHDOG_USEC"), os.environ.get("NOTIFY_SOCKET")
