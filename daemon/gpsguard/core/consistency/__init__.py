"""The multi-horizon consistency check (``check``), split by job: the horizons' z and CUSUM
tests (``horizons``), the along-track check against the odometer (``along``), the latched
track (``track``) and the calibration types (``models``)."""

from gpsguard.core.consistency.along import (
    ODOMETER_MEMORY_M,
    ODOMETER_MIN_LEARNT_M,
    AlongLevel,
    AlongTrack,
    OdometerScale,
    Persistence,
)
from gpsguard.core.consistency.check import SLOW_REFERENCE, ConsistencyCheck
from gpsguard.core.consistency.horizons import (
    ConsistencyResult,
    HorizonResult,
    cusum_step,
)
from gpsguard.core.consistency.models import (
    ConsistencyCalibration,
    ConsistencyConfig,
    ErrorModel,
    HorizonLimits,
    OdometerModel,
    wander_var_m2,
)
from gpsguard.core.consistency.track import LatchedTrack

__all__ = [
    "ODOMETER_MEMORY_M", "ODOMETER_MIN_LEARNT_M", "SLOW_REFERENCE", "AlongLevel", "AlongTrack",
    "ConsistencyCalibration", "ConsistencyCheck", "ConsistencyConfig", "ConsistencyResult",
    "ErrorModel", "HorizonLimits", "HorizonResult", "LatchedTrack", "OdometerModel",
    "OdometerScale", "Persistence", "cusum_step", "wander_var_m2",
]
