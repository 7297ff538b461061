"""The files a config names — the input DBC, the model, its calibrations — loaded once and checked.

``load_config`` calls ``load_artifacts`` and keeps the result on ``Config.artifacts``, so the
daemon is built from what was validated (never from a second read of the files), and every
problem with them is a ``ConfigError`` naming the config file and the key (exit 78).
"""

from __future__ import annotations

import errno
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cantools
from cantools.database.can import Database

from gpsguard.artifacts import (
    BUNDLED_PROFILES,
    bundled_artifacts,
    file_sha256,
    load_calibration_sections,
    load_model,
)
from gpsguard.core.consistency import ConsistencyCalibration
from gpsguard.core.detector import Calibration
from gpsguard.core.monitor import GPSGUARD
from gpsguard.core.predictor import MlpPredictor
from gpsguard.errors import CannotCreateError, ConfigError
from gpsguard.receiver_profile import AUTO_PROFILE, FALLBACK_PROFILE

if TYPE_CHECKING:
    from gpsguard.config import Config


@dataclass(frozen=True)
class DetectorFiles:
    """One receiver profile's model and calibration, loaded and checked."""

    model_path: Path
    calibration_path: Path
    model: MlpPredictor
    calibration: Calibration
    consistency: ConsistencyCalibration | None
    """The calibration's consistency section; None in ``paper`` mode, which does not use it."""
    calibration_sha256: str


@dataclass(frozen=True)
class Artifacts:
    """What the config's files hold, loaded once and checked against the config."""

    dbc: Database
    detectors: dict[str, DetectorFiles]
    """By profile: the configured one; with ``detector.profile = "auto"``, every bundled one."""
    initial: str
    """The profile the daemon is built with: the configured one, or auto's fallback."""

    @property
    def model(self) -> MlpPredictor:
        return self.detectors[self.initial].model

    @property
    def calibration(self) -> Calibration:
        return self.detectors[self.initial].calibration

    @property
    def consistency(self) -> ConsistencyCalibration | None:
        return self.detectors[self.initial].consistency

    @property
    def calibration_sha256(self) -> str:
        return self.detectors[self.initial].calibration_sha256


def load_artifacts(config: Config) -> Artifacts:
    """The DBC (with the configured signals), and each profile's model and calibration
    sections (``auto``: both bundled profiles', each loaded once)."""
    db = load_dbc(config)
    check_dbc(config, db)
    wants_consistency = config.detector.mode != "paper" and GPSGUARD.consistency is not None
    detector = config.detector
    if detector.profile != AUTO_PROFILE:
        files = {detector.profile: load_detector(config, detector.model, detector.calibration,
                                                 wants_consistency)}
        return Artifacts(db, files, detector.profile)
    files = {profile: load_detector(config, *bundled_artifacts(profile), wants_consistency)
             for profile in BUNDLED_PROFILES}
    return Artifacts(db, files, FALLBACK_PROFILE)


def load_dbc(config: Config) -> Database:
    """The input DBC (cantools, ``strict=False``); ConfigError naming ``can.dbc``."""
    path = config.can.dbc
    try:
        db = cantools.database.load_file(path, strict=False)
    except OSError as exc:
        raise ConfigError(config.path, "can.dbc", f"cannot read {path}: {exc.strerror or exc}") from exc
    except (cantools.database.UnsupportedDatabaseFormatError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(config.path, "can.dbc", f"{path} is not a loadable DBC: {exc}") from exc
    if not isinstance(db, Database):
        raise ConfigError(config.path, "can.dbc", f"{path} is a diagnostics database, not a DBC")
    return db


def check_dbc(config: Config, db: Database) -> None:
    """The configured messages and signals exist, and the outputs do not reuse their ids."""
    ids: dict[int, str] = {}
    for section, source in (("can.speed", config.can.speed), ("can.yaw_rate", config.can.yaw_rate)):
        names = sorted(m.name for m in db.messages)
        try:
            message = db.get_message_by_name(source.message)
        except KeyError:
            raise ConfigError(config.path, f"{section}.message",
                              f"no message {source.message!r} in {config.can.dbc} "
                              f"(it has: {_listing(names)})") from None
        signals = [s.name for s in message.signals]
        if source.signal not in signals:
            raise ConfigError(config.path, f"{section}.signal",
                              f"message {source.message!r} has no signal {source.signal!r} "
                              f"(it has: {_listing(signals)})")
        if not message.is_extended_frame:
            ids[message.frame_id] = source.message
    for key in ("alert_id", "status_id"):
        frame_id = getattr(config.output, key)
        if frame_id in ids:
            raise ConfigError(config.path, f"output.{key}",
                              f"0x{frame_id:X} is the input message {ids[frame_id]!r}")


def _listing(names: list[str], limit: int = 40) -> str:
    shown = ", ".join(names[:limit]) or "nothing"
    return shown + (f", … ({len(names) - limit} more)" if len(names) > limit else "")


def load_detector(config: Config, model_path: Path, calibration_path: Path,
                  with_consistency: bool) -> DetectorFiles:
    """A model and its calibration sections; their ValueErrors become ConfigErrors."""
    try:
        predictor = load_model(model_path)
    except ValueError as exc:
        raise ConfigError(config.path, "detector.model", str(exc)) from exc
    try:
        calibration, consistency = load_calibration_sections(calibration_path, predictor,
                                                             with_consistency)
        sha256 = file_sha256(calibration_path)
    except ValueError as exc:
        raise ConfigError(config.path, "detector.calibration", str(exc)) from exc
    return DetectorFiles(Path(model_path), Path(calibration_path), predictor, calibration,
                         consistency, sha256)


def check_writable_dirs(config: Config) -> None:
    """``log.dir`` and ``state.dir`` exist (made if missing) and take a new file; otherwise
    CannotCreateError (exit 73) naming the key and the path — at start, not at the first event.
    A folder it makes gets the fault log's mode (0750, whatever the umask)."""
    # imported here: gpsguard.faultlog's records import gpsguard.config, which imports this
    from gpsguard.faultlog.files import make_dir

    for key, folder in (("log.dir", config.log.dir), ("state.dir", config.state.dir)):
        try:
            if os.path.lexists(folder) and not os.path.isdir(folder):
                raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR))
            make_dir(Path(folder))
            with tempfile.TemporaryFile(dir=folder):
                pass
        except OSError as exc:
            raise CannotCreateError(f"{config.path}: {key}: cannot write in {Path(folder)}: "
                                    f"{exc.strerror or exc}") from None
