"""Model and calibration files: plain .npz (never unpickled) and JSON, validated on load.

The bundled defaults live in ``gpsguard/data`` (package data), so nothing has to be
trained to run; ``gpsguard defaults`` regenerates them.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import zipfile
import zlib
from dataclasses import asdict, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from gpsguard.core.build import build_monitor
from gpsguard.core.consistency import (
    ConsistencyCalibration,
    ErrorModel,
    HorizonLimits,
    OdometerModel,
)
from gpsguard.core.detector import Calibration
from gpsguard.core.monitor import Monitor
from gpsguard.core.predictor import DeadReckoningPredictor, MlpPredictor, ModelFileError, Predictor
from gpsguard.errors import BadInputError

CALIBRATION_FORMAT = "gpsguard-calibration-1"
BUNDLED_PROFILES: dict[str, tuple[str, str]] = {
    "hdd-like": ("model.npz", "calibration.json"),
    "consumer": ("model-consumer.npz", "calibration-consumer.json"),
    "phone": ("model-phone.npz", "calibration-phone.json"),
}
"""Receiver profile → its bundled (model, calibration): ``hdd-like`` for a 100 Hz RTK/DGPS
logger with cm-level noise, ``consumer`` for a 10 Hz receiver with metre-level wandering
error and multipath, ``phone`` for a 1 Hz receiver whose own filter lags, with a MEMS gyro
(docs/synthetic-drives.md; ``gpsguard defaults`` makes all three)."""
DEFAULT_PROFILE = "hdd-like"
NPZ_MAGIC = b"PK\x03\x04"
"""A .npz is a zip archive; every zip with entries starts with a local file header."""
MAX_N0 = 2**53
"""The adaptive detector's starting count must stay exact as a float (Welford's update)."""


class CalibrationFileError(BadInputError):
    """A calibration file is missing, malformed or does not fit the model."""


def bundled_path(name: str) -> Path:
    """Path of a bundled data file (``model.npz``, ``calibration.json`` …)."""
    return Path(str(resources.files("gpsguard") / "data" / name))


def bundled_artifacts(profile: str) -> tuple[Path, Path]:
    """(model, calibration) bundled for a receiver ``profile`` (``BUNDLED_PROFILES``)."""
    if profile not in BUNDLED_PROFILES:
        raise ValueError(f"no bundled model for profile {profile!r}; known: "
                         + ", ".join(BUNDLED_PROFILES))
    model, calibration = BUNDLED_PROFILES[profile]
    return bundled_path(model), bundled_path(calibration)


def load_model(path: str | Path) -> MlpPredictor:
    """An MLP from a .npz of plain arrays: never unpickled; any unreadable file → ModelFileError."""
    try:
        with open(path, "rb") as fh:
            magic = fh.read(len(NPZ_MAGIC))
        if magic != NPZ_MAGIC:  # else numpy would suggest allow_pickle, which must never be used
            raise ModelFileError(f"{path}: cannot read model file: not a gpsguard model (.npz, "
                                 f"an archive of arrays); it starts {magic!r}")
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except ModelFileError:
        raise
    # a truncated or corrupted archive raises BadZipFile, EOFError or zlib.error, not OSError
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise ModelFileError(f"{path}: cannot read model file: {exc}") from exc
    return MlpPredictor.from_arrays(arrays, str(path))


def save_model(predictor: MlpPredictor, path: str | Path) -> str:
    """Write ``predictor`` as .npz atomically; returns its identity."""
    arrays = predictor.to_arrays()
    tmp = Path(f"{path}.tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)  # type: ignore[arg-type]
    os.replace(tmp, path)
    return predictor.identity


def predictor_for(name: str, model_path: str | Path | None = None) -> Predictor:
    """``"mlp"`` (from ``model_path`` or the bundled model) or ``"dead-reckoning"``."""
    if name == "dead-reckoning":
        return DeadReckoningPredictor()
    if name == "mlp":
        return load_model(model_path or bundled_path("model.npz"))
    raise ValueError(f"unknown predictor {name!r}; known: mlp, dead-reckoning")


def save_calibration(document: dict[str, Any], path: str | Path) -> None:
    tmp = Path(f"{path}.tmp")
    tmp.write_text(json.dumps(dict(document, format=CALIBRATION_FORMAT), indent=2,
                              sort_keys=True) + "\n")
    os.replace(tmp, path)


def load_calibration_document(path: str | Path) -> dict[str, Any]:
    try:
        document = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise CalibrationFileError(f"{path}: cannot read calibration: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise CalibrationFileError(f"{path}: not JSON (line {exc.lineno}): {exc.msg}") from exc
    except UnicodeDecodeError as exc:
        raise CalibrationFileError(f"{path}: not JSON: not UTF-8 ({exc.reason})") from exc
    except ValueError as exc:  # e.g. an integer literal longer than Python converts
        raise CalibrationFileError(f"{path}: not JSON: {exc}") from exc
    if not isinstance(document, dict) or document.get("format") != CALIBRATION_FORMAT:
        raise CalibrationFileError(f"{path}: 'format' must be {CALIBRATION_FORMAT!r}")
    return document


def load_calibration(path: str | Path, predictor: Predictor) -> Calibration:
    """The calibration section for ``predictor`` from a calibration file, validated."""
    return _calibration_section(load_calibration_document(path), path, predictor)


def load_calibration_sections(path: str | Path, predictor: Predictor, with_consistency: bool
                              ) -> tuple[Calibration, ConsistencyCalibration | None]:
    """The detector's section and (``with_consistency``) the consistency section, from one read."""
    document = load_calibration_document(path)
    calibration = _calibration_section(document, path, predictor)
    consistency = _consistency_section(document, path, predictor) if with_consistency else None
    return calibration, consistency


def _calibration_section(document: dict[str, Any], path: str | Path,
                         predictor: Predictor) -> Calibration:
    sections = document.get("predictors")
    if not isinstance(sections, dict) or predictor.name not in sections:
        raise CalibrationFileError(f"{path}: no 'predictors.{predictor.name}' section")
    section = sections[predictor.name]
    if not isinstance(section, dict):
        raise CalibrationFileError(f"{path}: 'predictors.{predictor.name}' must be an object, "
                                   f"got {section!r}")
    identity = getattr(predictor, "identity", None)
    if section.get("predictor_identity") not in (None, identity):
        raise CalibrationFileError(
            f"{path}: 'predictors.{predictor.name}.predictor_identity' is "
            f"{section.get('predictor_identity')}, but the model is {identity}")
    return calibration_from_dict(section, f"{path}: predictors.{predictor.name}")


def calibration_from_dict(section: dict[str, Any], where: str) -> Calibration:
    values: dict[str, Any] = {}
    for f in fields(Calibration):
        if f.name not in section:
            if f.default is not f.default_factory:  # has a default
                continue
            raise CalibrationFileError(f"{where}: missing '{f.name}'")
        value = section[f.name]
        if f.name == "n0":
            if isinstance(value, bool) or not isinstance(value, int) or not 2 <= value <= MAX_N0:
                raise CalibrationFileError(f"{where}.n0: must be an integer from 2 to {MAX_N0}, "
                                           f"got {value!r}")
        else:
            value = _finite(value)
            if value is None:
                raise CalibrationFileError(f"{where}.{f.name}: must be a finite number, "
                                           f"got {section[f.name]!r}")
        values[f.name] = value
    cal = Calibration(**values)
    for key in ("displacement_threshold_m", "speed_threshold_mps", "sigma0_m", "epsilon_sigmas",
                "standstill_threshold_m", "standstill_motion_threshold_m"):
        if not getattr(cal, key) > 0:
            raise CalibrationFileError(f"{where}.{key}: must be positive")
    for key in ("mu0_m", "moving_speed_mps", "step_revert_s", "reference_baseline_m",
                "reference_noise_m", "reference_wander_m2_s", "quantum_north_m",
                "quantum_east_m"):
        if getattr(cal, key) < 0:
            raise CalibrationFileError(f"{where}.{key}: must not be negative")
    return cal


def _finite(value: Any) -> float | None:
    """``value`` as a finite float; None for anything else (bools, strings, NaN, 10**400)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        number = float(value)
    except OverflowError:
        return None
    return number if math.isfinite(number) else None


def calibration_to_dict(cal: Calibration) -> dict[str, Any]:
    return asdict(cal)


def load_consistency(path: str | Path, predictor: Predictor) -> ConsistencyCalibration:
    """The ``predictors.<name>.consistency`` section of a calibration file, validated."""
    return _consistency_section(load_calibration_document(path), path, predictor)


def _consistency_section(document: dict[str, Any], path: str | Path,
                         predictor: Predictor) -> ConsistencyCalibration:
    where = f"{path}: predictors.{predictor.name}.consistency"
    section = document.get("predictors", {}).get(predictor.name, {}).get("consistency")
    if section is None:
        raise CalibrationFileError(f"{where}: missing (recalibrate with this gpsguard: "
                                   "`gpsguard calibrate` writes it)")
    return consistency_from_dict(section, where)


def consistency_from_dict(section: Any, where: str) -> ConsistencyCalibration:
    if not isinstance(section, dict):
        raise CalibrationFileError(f"{where}: must be an object")
    model = ErrorModel(
        gps_noise_m=_number(section, "gps_noise_m", where, positive=True),
        distance_sigma=_number(section, "distance_sigma", where),
        bias_sigma_rps=_number(section, "bias_sigma_rps", where),
        track_distance_sigma=_number(section, "track_distance_sigma", where),
        # optional (files from before the receiver's wandering error was modelled: none)
        markov_sigma_m=(_number(section, "markov_sigma_m", where)
                        if "markov_sigma_m" in section else 0.0),
        markov_tau_s=(_number(section, "markov_tau_s", where)
                      if "markov_tau_s" in section else 0.0),
        gap_sigma_factor=(_number(section, "gap_sigma_factor", where, positive=True)
                          if "gap_sigma_factor" in section else 1.0))
    horizons = section.get("horizons")
    if not isinstance(horizons, list) or not horizons:
        raise CalibrationFileError(f"{where}.horizons: must be a non-empty list")
    limits = []
    for i, h in enumerate(horizons):
        at = f"{where}.horizons[{i}]"
        if not isinstance(h, dict):
            raise CalibrationFileError(f"{at}: must be an object")
        limits.append(HorizonLimits(_number(h, "horizon_s", at, positive=True),
                                    _number(h, "z_threshold", at, positive=True),
                                    _number(h, "cusum_slack", at),
                                    _number(h, "cusum_threshold", at, positive=True),
                                    # optional (files from before the odometer check: none)
                                    (_number(h, "odometer_threshold", at, positive=True)
                                     if "odometer_threshold" in h else math.inf),
                                    # optional (files from before the per-drive level: none)
                                    (_number(h, "odometer_mean_z2", at)
                                     if "odometer_mean_z2" in h else 0.0)))
    spans = [h.horizon_s for h in limits]
    if spans != sorted(set(spans)):
        raise CalibrationFileError(f"{where}.horizons: horizon_s must increase, got {spans}")
    odometer = None
    if "odometer" in section:
        at = f"{where}.odometer"
        o = section["odometer"]
        if not isinstance(o, dict):
            raise CalibrationFileError(f"{at}: must be an object")
        odometer = OdometerModel(_number(o, "noise_m", at, positive=True),
                                 _number(o, "distance_sigma", at), _number(o, "learn_var", at),
                                 _number(o, "persist_s", at), _number(o, "wander_m", at),
                                 _number(o, "wander_tau_s", at))
    return ConsistencyCalibration(model, tuple(limits), odometer)


def _number(section: dict[str, Any], key: str, where: str, positive: bool = False) -> float:
    if key not in section:
        raise CalibrationFileError(f"{where}: missing '{key}'")
    value = section[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise CalibrationFileError(f"{where}.{key}: must be a finite number, got {value!r}")
    if value < 0 or (positive and value == 0):
        raise CalibrationFileError(f"{where}.{key}: must be {'positive' if positive else 'at least 0'}"
                                   f", got {value!r}")
    return float(value)


def gpsguard_monitor(path: str | Path, predictor: Predictor, mode: str = "gpsguard") -> Monitor:
    """A monitor of ``mode`` (``core.build``) for ``predictor`` from a calibration file: the
    detector's section and, for the ``gpsguard`` mode, its consistency section."""
    consistency = load_consistency(path, predictor) if mode == "gpsguard" else None
    return build_monitor(load_calibration(path, predictor), mode, consistency)


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes, hex: a calibration's id."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 16), b""):
            digest.update(block)
    return digest.hexdigest()


def version_text() -> str:
    """``gpsguard --version``: the version, then each bundled profile's model and calibration ids."""
    from gpsguard import __version__

    lines = [f"gpsguard {__version__}"]
    for profile in BUNDLED_PROFILES:
        model, calibration = bundled_artifacts(profile)
        lines.append(f"{profile}: model {load_model(model).identity} ({model.name}), calibration "
                     f"sha256 {file_sha256(calibration)[:16]} ({calibration.name})")
    return "\n".join(lines)
