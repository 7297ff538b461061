"""One 0.1 s epoch through the core: the front end's motion → the predictor → the monitor.

The daemon (``runtime.pipeline``), ``gpsguard evaluate``, ``calibrate``, ``train`` and the
benchmarks all step the core with ``run_epoch``. The front end depends on the CAN samples
alone, so an offline caller may run it over a whole drive first and hand each epoch's
motion in; likewise a batch prediction of the same windows (``replayed``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.monitor import GpsFix, Verdict
from gpsguard.core.motion import EpochMotion

PredictBody = Callable[[NDArray[np.float64]], NDArray[np.float64]]
"""Window features (n_windows, 40) → body-frame displacements (n_windows, 2), m."""


class EpochMonitor(Protocol):
    """The monitor interface every detector row implements (``core.monitor.Monitor``)."""

    def update(self, motion: EpochMotion, body_disp_m: NDArray[np.float64],
               fix: GpsFix | None) -> Verdict | None: ...

    def sensors_lost(self) -> None: ...


def run_epoch(monitor: EpochMonitor, motion: EpochMotion | None, predict_body: PredictBody,
              fix: GpsFix | None) -> Verdict | None:
    """Step ``monitor`` over one epoch; ``motion`` None: a CAN signal was stale, nothing
    can be predicted. Returns the verdict when ``fix`` could be compared."""
    if motion is None:
        monitor.sensors_lost()
        return None
    return monitor.update(motion, predict_body(motion.features), fix)


def replayed(bodies: Iterable[NDArray[np.float64] | None]) -> PredictBody:
    """A predictor that hands out ``bodies`` (a batch prediction of the same epochs'
    windows; None where the epoch had no motion) one epoch after the other."""
    given = (b for b in bodies if b is not None)

    def predict_body(features: NDArray[np.float64]) -> NDArray[np.float64]:
        return next(given)

    return predict_body
