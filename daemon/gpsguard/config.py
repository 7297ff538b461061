"""The daemon's configuration: one TOML file, every key validated, frozen dataclasses out.

A bad file is a start-up failure with one message that names the file and the key
(``/etc/gpsguard/gpsguard.toml: can.speed.unit: must be one of …``); the daemon prints it
and exits with ``EX_CONFIG`` (78), which the unit's ``RestartPreventExitStatus`` keeps
from being restarted in a loop. Validation goes as far as loading the DBC, the model and
the calibration, so a config that loads is one the daemon can run with.

Relative paths are taken from the config file's folder; ``""`` for ``can.dbc``,
``detector.model`` or ``detector.calibration`` means the file bundled with the package
for ``detector.profile``.
"""

from __future__ import annotations

import math
import os
import tomllib
import urllib.parse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database.can import Database

from gpsguard.artifacts import (
    BUNDLED_PROFILES,
    DEFAULT_PROFILE,
    bundled_path,
    load_calibration,
    load_model,
)
from gpsguard.core.detector import Calibration
from gpsguard.core.predictor import MlpPredictor

EX_CONFIG = 78
"""sysexits.h: configuration error. The systemd unit does not restart on it."""

SPEED_UNITS: dict[str, float] = {"km/h": 1.0 / 3.6, "m/s": 1.0, "mph": 0.44704}
"""Speed unit → metres per second per unit."""
YAW_RATE_UNITS: dict[str, float] = {"deg/s": math.pi / 180.0, "rad/s": 1.0}
"""Yaw rate unit → radians per second per unit."""
YAW_POSITIVE: dict[str, float] = {"left": 1.0, "right": -1.0}
"""Sign that turns the DBC's yaw rate into gpsguard's convention (positive = left, CCW)."""
DETECTOR_MODES = ("gpsguard", "paper")
LOG_LEVELS = ("debug", "info", "warning", "error")
GPS_BAUDS = (4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
NO_BITRATE_INTERFACES = frozenset({"socketcan", "virtual", "udp_multicast", "socketcand", "serial"})
"""python-can interfaces whose bit rate is not set by the bus object (SocketCAN: ``ip link``)."""
STANDARD_ID_MASK = 0x7FF
EXTENDED_ID_MASK = 0x1FFFFFFF
BUNDLED_DBC = "gpsguard.dbc"
GPSD_DEFAULT_PORT = 2947
SERIAL_ONLY_GPS_KEYS = ("port", "baud")
"""gps keys that describe a serial port, and so cannot be combined with gps.source."""


class ConfigError(Exception):
    """A config file that cannot be used. ``key`` is the dotted key, or None for the file."""

    def __init__(self, path: str | Path, key: str | None, reason: str) -> None:
        self.path = str(path)
        self.key = key
        self.reason = reason
        super().__init__(f"{self.path}: {key}: {reason}" if key else f"{self.path}: {reason}")


@dataclass(frozen=True)
class SpeedInput:
    """Where the vehicle speed comes from: one signal of one DBC message."""

    message: str
    signal: str
    unit: str
    stale_after_s: float

    @property
    def mps_per_unit(self) -> float:
        """Factor from the signal's physical value to metres per second."""
        return SPEED_UNITS[self.unit]


@dataclass(frozen=True)
class YawRateInput:
    """Where the yaw rate comes from, and which way the DBC counts it positive."""

    message: str
    signal: str
    unit: str
    positive: str
    stale_after_s: float

    @property
    def rps_per_unit(self) -> float:
        """Signed factor from the signal's physical value to rad/s, positive left (CCW)."""
        return YAW_RATE_UNITS[self.unit] * YAW_POSITIVE[self.positive]


@dataclass(frozen=True)
class CanConfig:
    interface: str
    channel: str
    bitrate: int | None
    dbc: Path
    speed: SpeedInput
    yaw_rate: YawRateInput
    hold_s: float = 0.02
    """How far past a signal's newest frame its value may be held to judge a GPS epoch at once."""

    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``can.Bus``: only this config applies (``ignore_config``)."""
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel,
                                  "ignore_config": True}
        if self.bitrate is not None and self.interface not in NO_BITRATE_INTERFACES:
            kwargs["bitrate"] = self.bitrate
        return kwargs


@dataclass(frozen=True)
class GpsdAddress:
    """Where gpsd listens (``gps.source = "gpsd://HOST:PORT"``)."""

    host: str
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"gpsd://{host}:{self.port}"


@dataclass(frozen=True)
class GpsConfig:
    port: str
    """The serial port, when ``gpsd`` is None."""
    baud: int
    rate_hz: int
    """0 = detect the fix rate from the data."""
    latency_s: float
    stale_after_s: float
    gpsd: GpsdAddress | None = None
    """Read NMEA from gpsd instead of a serial port."""

    @property
    def source_name(self) -> str:
        """The GPS input as the log names it: the serial port, or the gpsd URL."""
        return str(self.gpsd) if self.gpsd is not None else self.port


@dataclass(frozen=True)
class OutputConfig:
    alert_id: int
    status_id: int
    alert_rate_hz: int


@dataclass(frozen=True)
class DetectorConfig:
    mode: str
    model: Path
    calibration: Path
    profile: str = DEFAULT_PROFILE
    """The receiver profile whose bundled model and calibration ``""`` stands for."""


@dataclass(frozen=True)
class LogConfig:
    dir: Path
    max_bytes: int
    backups: int
    freeze_frame_s: float
    level: str


@dataclass(frozen=True)
class StateConfig:
    dir: Path
    save_interval_s: float
    """How often the adaptive state is saved while running (daemon clock seconds)."""


@dataclass(frozen=True)
class Config:
    path: Path
    can: CanConfig
    gps: GpsConfig
    output: OutputConfig
    detector: DetectorConfig
    log: LogConfig
    state: StateConfig


_REQUIRED = object()


class _Table:
    """One TOML table being read: typed getters, then ``done()`` rejects unknown keys."""

    def __init__(self, data: dict[str, Any], prefix: str, file: Path) -> None:
        self.data = data
        self.prefix = prefix
        self.file = file
        self.seen: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, reason: str) -> ConfigError:
        return ConfigError(self.file, self.key(name), reason)

    def raw(self, name: str, default: Any) -> Any:
        self.seen.add(name)
        if name in self.data:
            return self.data[name]
        if default is _REQUIRED:
            raise self.error(name, "required key is missing")
        return default

    def table(self, name: str) -> _Table:
        value = self.raw(name, {})
        if not isinstance(value, dict):
            raise self.error(name, f"must be a table ([{self.key(name)}]), got {_describe(value)}")
        return _Table(value, self.key(name), self.file)

    def string(self, name: str, default: Any = _REQUIRED, allow_empty: bool = False) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {_describe(value)}")
        if not value and not allow_empty:
            raise self.error(name, "must not be empty")
        if any(ord(ch) < 0x20 or ord(ch) == 0x7F for ch in value):
            # no name, path or device has one; a NUL would only fail later, deep in the runtime
            raise self.error(name, f"must not contain control characters, got {value!r}")
        return value

    def choice(self, name: str, choices: tuple[str, ...], default: Any = _REQUIRED) -> str:
        value = self.string(name, default, allow_empty=True)
        if value not in choices:
            raise self.error(name, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def integer(self, name: str, default: Any, lo: int, hi: int) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer, got {_describe(value)}")
        if not lo <= value <= hi:
            raise self.error(name, f"must be between {lo} and {hi}, got {value}")
        return value

    def number(self, name: str, default: Any, lo: float, hi: float) -> float:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(name, f"must be a number, got {_describe(value)}")
        if not (math.isfinite(value) and lo <= value <= hi):
            raise self.error(name, f"must be between {lo:g} and {hi:g}, got {value!r}")
        return float(value)

    def path(self, name: str, default: Any, bundled: str | None = None) -> Path:
        """A path relative to the config's folder; ``""`` means the bundled file ``bundled``."""
        value = self.string(name, default, allow_empty=bundled is not None)
        if not value and bundled is not None:
            return bundled_path(bundled)
        return Path(os.path.abspath(self.file.parent / value))

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.seen)
        if unknown:
            known = ", ".join(sorted(self.seen)) or "none"
            raise self.error(unknown[0], f"unknown key (known keys here: {known})")


def _describe(value: Any) -> str:
    kind = {dict: "table", list: "array", str: "string", bool: "boolean", int: "integer",
            float: "float"}.get(type(value), type(value).__name__)
    return f"{value!r} ({kind})" if kind != "table" else "a table"


def load_config(path: str | Path) -> Config:
    """Read, validate and resolve a config file; raises ConfigError on any problem."""
    file = Path(path)
    try:
        with open(file, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(file, None, f"cannot read config: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(file, None, f"invalid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(file, None, f"invalid TOML: not UTF-8 ({exc.reason})") from exc
    config = parse_config(data, file)
    db = load_dbc(config)
    check_dbc(config, db)
    load_detector(config)
    return config


def parse_config(data: dict[str, Any], file: Path) -> Config:
    """Types, ranges and unknown keys of already-parsed TOML; files are not opened."""
    root = _Table(data, "", file)
    config = Config(path=file, can=_can(root.table("can")), gps=_gps(root.table("gps")),
                    output=_output(root.table("output")), detector=_detector(root.table("detector")),
                    log=_log(root.table("log")), state=_state(root.table("state")))
    root.done()
    return config


def _can(t: _Table) -> CanConfig:
    interface = t.string("interface", "socketcan")
    if interface not in can.interfaces.VALID_INTERFACES:
        raise t.error("interface", f"unknown python-can interface {interface!r} (known: "
                      f"{', '.join(sorted(can.interfaces.VALID_INTERFACES))})")
    bitrate = t.raw("bitrate", None)
    cfg = CanConfig(
        interface=interface,
        channel=t.string("channel"),
        bitrate=None if bitrate is None else t.integer("bitrate", None, 5_000, 1_000_000),
        dbc=t.path("dbc", "", bundled=BUNDLED_DBC),
        speed=_speed(t.table("speed")),
        yaw_rate=_yaw_rate(t.table("yaw_rate")),
        hold_s=t.number("hold_s", 0.02, 0.0, 0.1))
    t.done()
    return cfg


def _speed(t: _Table) -> SpeedInput:
    cfg = SpeedInput(message=t.string("message", "GPSGUARD_SPEED"),
                     signal=t.string("signal", "SPEED"),
                     unit=t.choice("unit", tuple(SPEED_UNITS), "km/h"),
                     stale_after_s=t.number("stale_after_s", 0.25, 0.01, 10.0))
    t.done()
    return cfg


def _yaw_rate(t: _Table) -> YawRateInput:
    cfg = YawRateInput(message=t.string("message", "GPSGUARD_YAW_RATE"),
                       signal=t.string("signal", "YAW_RATE"),
                       unit=t.choice("unit", tuple(YAW_RATE_UNITS), "deg/s"),
                       positive=t.choice("positive", tuple(YAW_POSITIVE), "left"),
                       stale_after_s=t.number("stale_after_s", 0.25, 0.01, 10.0))
    t.done()
    return cfg


def _gps(t: _Table) -> GpsConfig:
    baud = t.integer("baud", 9600, 1, 4_000_000)
    if baud not in GPS_BAUDS:
        raise t.error("baud", f"must be one of {', '.join(map(str, GPS_BAUDS))}, got {baud}")
    gpsd = None
    if "source" in t.data:
        gpsd = _gpsd_address(t, t.string("source"))
        both = [key for key in SERIAL_ONLY_GPS_KEYS if key in t.data]
        if both:
            raise t.error("source", f"cannot be combined with gps.{both[0]}, which is for a serial "
                          "port: set gps.source (gpsd) or gps.port (serial), not both")
    cfg = GpsConfig(port=t.string("port", "/dev/ttyACM0"), baud=baud,
                    rate_hz=t.integer("rate_hz", 0, 0, 20),
                    latency_s=t.number("latency_s", 0.0, -1.0, 1.0),
                    stale_after_s=t.number("stale_after_s", 1.5, 0.05, 10.0),
                    gpsd=gpsd)
    t.done()
    return cfg


def _gpsd_address(t: _Table, source: str) -> GpsdAddress:
    try:
        return parse_gpsd_url(source)
    except ValueError as exc:
        raise t.error("source", str(exc)) from None


def parse_gpsd_url(source: str) -> GpsdAddress:
    """``gpsd://HOST[:PORT]`` (port 2947 if left out; IPv6 hosts in brackets); ValueError
    saying what is expected otherwise."""
    expected = 'must be "gpsd://HOST:PORT" (e.g. "gpsd://127.0.0.1:2947")'
    try:
        url = urllib.parse.urlsplit(source)
        port = url.port
    except ValueError as exc:
        raise ValueError(f"{expected}, got {source!r} ({exc})") from None
    if url.scheme != "gpsd":
        raise ValueError(f"{expected}, got {source!r}; a serial port goes in gps.port")
    if not url.hostname or url.username is not None or url.path not in ("", "/") \
            or url.query or url.fragment or port == 0:
        raise ValueError(f"{expected}, got {source!r}")
    return GpsdAddress(url.hostname, GPSD_DEFAULT_PORT if port is None else port)


def _output(t: _Table) -> OutputConfig:
    cfg = OutputConfig(alert_id=t.integer("alert_id", 0x5A0, 0, STANDARD_ID_MASK),
                       status_id=t.integer("status_id", 0x5A1, 0, STANDARD_ID_MASK),
                       alert_rate_hz=t.integer("alert_rate_hz", 10, 1, 100))
    if cfg.alert_id == cfg.status_id:
        raise t.error("status_id", f"must differ from output.alert_id (both 0x{cfg.alert_id:X})")
    t.done()
    return cfg


def _detector(t: _Table) -> DetectorConfig:
    profile = t.choice("profile", tuple(BUNDLED_PROFILES), DEFAULT_PROFILE)
    model, calibration = BUNDLED_PROFILES[profile]
    cfg = DetectorConfig(mode=t.choice("mode", DETECTOR_MODES, "gpsguard"),
                         model=t.path("model", "", bundled=model),
                         calibration=t.path("calibration", "", bundled=calibration),
                         profile=profile)
    t.done()
    return cfg


def _log(t: _Table) -> LogConfig:
    cfg = LogConfig(dir=t.path("dir", "/var/log/gpsguard"),
                    max_bytes=t.integer("max_bytes", 10_000_000, 65_536, 10**10),
                    backups=t.integer("backups", 5, 1, 1000),
                    freeze_frame_s=t.number("freeze_frame_s", 10, 0.0, 120.0),
                    level=t.choice("level", LOG_LEVELS, "info"))
    t.done()
    return cfg


def _state(t: _Table) -> StateConfig:
    cfg = StateConfig(dir=t.path("dir", "/var/lib/gpsguard"),
                      save_interval_s=t.number("save_interval_s", 60, 0.1, 3600.0))
    t.done()
    return cfg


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


def load_detector(config: Config) -> tuple[MlpPredictor, Calibration]:
    """The model and its calibration section; their ValueErrors become ConfigErrors."""
    try:
        predictor = load_model(config.detector.model)
    except ValueError as exc:
        raise ConfigError(config.path, "detector.model", str(exc)) from exc
    try:
        calibration = load_calibration(config.detector.calibration, predictor)
    except ValueError as exc:
        raise ConfigError(config.path, "detector.calibration", str(exc)) from exc
    return predictor, calibration


def can_filters(config: Config, db: Database) -> list[dict[str, Any]]:
    """python-can receive filters that pass exactly the configured input messages."""
    filters: list[dict[str, Any]] = []
    for source in (config.can.speed, config.can.yaw_rate):
        message = db.get_message_by_name(source.message)
        extended = bool(message.is_extended_frame)
        entry = {"can_id": message.frame_id,
                 "can_mask": EXTENDED_ID_MASK if extended else STANDARD_ID_MASK,
                 "extended": extended}
        if entry not in filters:
            filters.append(entry)
    return filters
