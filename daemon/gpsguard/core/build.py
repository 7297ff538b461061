"""The one place a monitor is built: from a predictor's calibration, its consistency
calibration and a mode. Pure: it takes loaded objects and reads no file.

A receiver's position grid (``core.quantum.PositionQuantum``, measured from its fixes) is
carried into the calibration's error model here, for every mode but ``paper``.

Modes: ``gpsguard`` (the per-epoch checks, the consistency horizons and the latched alarm;
needs the consistency calibration), ``gpsguard-epoch`` (the per-epoch checks alone),
``static-only`` (those with a static threshold), ``paper`` (the method as published:
the paper's attack types, no hold; ``paper_calibration`` strips what it did not have) and
``observing`` (never flags, so it learns from every epoch; with a consistency calibration
it measures the horizons' residuals: what ``calibrate`` and ``train`` run).
"""

from __future__ import annotations

import math
from dataclasses import replace

from gpsguard.core.consistency import ConsistencyCalibration, ConsistencyConfig
from gpsguard.core.detector import Calibration, Detector
from gpsguard.core.monitor import (
    GPSGUARD_EPOCH,
    GPSGUARD_LATCHED,
    PAPER,
    Monitor,
    MonitorConfig,
)
from gpsguard.core.quantum import PositionQuantum, quantized_calibration, quantized_consistency

MODES = ("gpsguard", "gpsguard-epoch", "static-only", "paper", "observing")


def build_monitor(calibration: Calibration, mode: str = "gpsguard",
                  consistency: ConsistencyCalibration | None = None,
                  quantum: PositionQuantum | None = None) -> Monitor:
    """A fresh monitor of ``mode`` on ``calibration`` (the predictor's section); with the
    receiver's position grid ``quantum`` carried into its error model (``core.quantum``;
    what the calibration's own grid already holds is not added twice), except in ``paper``
    mode, the method as published."""
    extra = (None if quantum is None or mode == "paper"
             else quantum.beyond(calibration.quantum_north_m, calibration.quantum_east_m))
    if extra is not None:
        calibration = quantized_calibration(calibration, extra)
        if consistency is not None:
            consistency = quantized_consistency(consistency, extra)
    if mode == "gpsguard":
        return Monitor(Detector(calibration), config=GPSGUARD_LATCHED, consistency=consistency)
    if mode == "gpsguard-epoch":
        return Monitor(Detector(calibration), config=GPSGUARD_EPOCH)
    if mode == "static-only":
        return Monitor(Detector(calibration, adaptive=False), config=GPSGUARD_EPOCH)
    if mode == "paper":
        return Monitor(Detector(calibration, paper_types=True), config=PAPER)
    if mode == "observing":
        config = (MonitorConfig(consistency=ConsistencyConfig()) if consistency is not None
                  else MonitorConfig())
        return Monitor(Detector(calibration, adaptive=False), config=config,
                       consistency=consistency)
    raise ValueError(f"unknown monitor mode {mode!r} (one of {', '.join(MODES)})")


def paper_calibration(calibration: Calibration) -> Calibration:
    """``calibration`` as the published method has it: no standstill check, no summed
    learning, no step hold, no receiver error model."""
    return replace(calibration, standstill_threshold_m=math.inf,
                   standstill_motion_threshold_m=math.inf, reference_baseline_m=0.0,
                   step_revert_s=0.0, reference_noise_m=0.0, reference_wander_m2_s=0.0)


def observing_thresholds(reference_baseline_m: float = 0.0,
                          receiver: tuple[float, float] = (0.0, 0.0)) -> Calibration:
    """Thresholds at infinity (an ``observing`` monitor flags nothing); the reference's
    ``reference_baseline_m`` and the receiver's (``reference_noise_m``,
    ``reference_wander_m2_s``) as a calibration sets them."""
    inf = math.inf
    return Calibration(inf, inf, 0.0, 1.0, 2, reference_baseline_m=reference_baseline_m,
                       reference_noise_m=receiver[0], reference_wander_m2_s=receiver[1])
