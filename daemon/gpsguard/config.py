"""The daemon's configuration: one TOML file, every key validated, frozen dataclasses out.

A bad file is a start-up failure with one message that names the file and the key
(``/etc/gpsguard/gpsguard.toml: can.speed.unit: must be one of …``); the daemon prints it
and exits with ``EX_CONFIG`` (78), which the unit's ``RestartPreventExitStatus`` keeps
from being restarted in a loop. Validation goes as far as loading the DBC, the model and
the calibrations (``config_artifacts``), once: a config that loads is one the daemon can
run with, and the daemon is built from what was loaded (``Config.loaded``). The key reader
is ``config_table.Table``.

Relative paths are taken from the config file's folder; ``""`` for ``can.dbc``,
``detector.model`` or ``detector.calibration`` means the file bundled with the package
for ``detector.profile``. ``detector.profile = "auto"`` (the default unless the config names
a model or calibration of its own; then ``hdd-like``, as before auto) loads every bundled
profile and lets the receiver choose (``receiver_profile``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from gpsguard.artifacts import BUNDLED_PROFILES, DEFAULT_PROFILE
from gpsguard.config_artifacts import Artifacts, load_artifacts
from gpsguard.config_artifacts import load_dbc as load_dbc
from gpsguard.config_table import Table
from gpsguard.errors import EX_CONFIG as EX_CONFIG
from gpsguard.errors import ConfigError
from gpsguard.receiver_profile import AUTO_PROFILE, FALLBACK_PROFILE

SPEED_UNITS: dict[str, float] = {"km/h": 1.0 / 3.6, "m/s": 1.0, "mph": 0.44704}
"""Speed unit → metres per second per unit."""
YAW_RATE_UNITS: dict[str, float] = {"deg/s": math.pi / 180.0, "rad/s": 1.0}
"""Yaw rate unit → radians per second per unit."""
YAW_POSITIVE: dict[str, float] = {"left": 1.0, "right": -1.0}
"""Sign that turns the DBC's yaw rate into gpsguard's convention (positive = left, CCW)."""
DETECTOR_PROFILES = (AUTO_PROFILE, *BUNDLED_PROFILES)
DETECTOR_MODES = ("gpsguard", "paper")
LOG_LEVELS = ("debug", "info", "warning", "error")
GPS_BAUDS = (4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
NO_BITRATE_INTERFACES = frozenset({"socketcan", "virtual", "udp_multicast", "socketcand", "serial"})
"""python-can interfaces whose bit rate is not set by the bus object (SocketCAN: ``ip link``)."""
STANDARD_ID_MASK = 0x7FF
BUNDLED_DBC = "gpsguard.dbc"
GPSD_DEFAULT_PORT = 2947
SERIAL_ONLY_GPS_KEYS = ("port", "baud")
"""gps keys that describe a serial port, and so cannot be combined with gps.source."""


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
    profile: str = AUTO_PROFILE
    """The receiver profile whose bundled model and calibration ``""`` stands for; ``auto``:
    chosen from the receiver (``model`` and ``calibration`` are then the fallback's)."""

    @property
    def auto(self) -> bool:
        return self.profile == AUTO_PROFILE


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
    artifacts: Artifacts | None = field(default=None, compare=False, repr=False)
    """The DBC, model and calibrations the config names, loaded and checked once by
    ``load_config``; None only from ``parse_config``, which opens no file."""

    @property
    def loaded(self) -> Artifacts:
        """``artifacts``, which ``load_config`` always sets."""
        if self.artifacts is None:
            raise ConfigError(self.path, None, "its DBC, model and calibration were never loaded "
                              "(load_config loads them; parse_config only checks the keys)")
        return self.artifacts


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
    return dataclasses.replace(config, artifacts=load_artifacts(config))


def parse_config(data: dict[str, Any], file: Path) -> Config:
    """Types, ranges and unknown keys of already-parsed TOML; files are not opened."""
    root = Table(data, "", file)
    config = Config(path=file, can=_can(root.table("can")), gps=_gps(root.table("gps")),
                    output=_output(root.table("output")), detector=_detector(root.table("detector")),
                    log=_log(root.table("log")), state=_state(root.table("state")))
    root.done()
    return config


def _can(t: Table) -> CanConfig:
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


def _speed(t: Table) -> SpeedInput:
    cfg = SpeedInput(message=t.string("message", "GPSGUARD_SPEED"),
                     signal=t.string("signal", "SPEED"),
                     unit=t.choice("unit", tuple(SPEED_UNITS), "km/h"),
                     stale_after_s=t.number("stale_after_s", 0.25, 0.01, 10.0))
    t.done()
    return cfg


def _yaw_rate(t: Table) -> YawRateInput:
    cfg = YawRateInput(message=t.string("message", "GPSGUARD_YAW_RATE"),
                       signal=t.string("signal", "YAW_RATE"),
                       unit=t.choice("unit", tuple(YAW_RATE_UNITS), "deg/s"),
                       positive=t.choice("positive", tuple(YAW_POSITIVE), "left"),
                       stale_after_s=t.number("stale_after_s", 0.25, 0.01, 10.0))
    t.done()
    return cfg


def _gps(t: Table) -> GpsConfig:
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


def _gpsd_address(t: Table, source: str) -> GpsdAddress:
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


def _output(t: Table) -> OutputConfig:
    cfg = OutputConfig(alert_id=t.integer("alert_id", 0x5A0, 0, STANDARD_ID_MASK),
                       status_id=t.integer("status_id", 0x5A1, 0, STANDARD_ID_MASK),
                       alert_rate_hz=t.integer("alert_rate_hz", 10, 1, 100))
    if cfg.alert_id == cfg.status_id:
        raise t.error("status_id", f"must differ from output.alert_id (both 0x{cfg.alert_id:X})")
    t.done()
    return cfg


def _detector(t: Table) -> DetectorConfig:
    own_files = [key for key in ("model", "calibration") if t.data.get(key, "")]
    # a config that names its own files keeps the profile their "" partner meant before auto
    profile = t.choice("profile", DETECTOR_PROFILES, DEFAULT_PROFILE if own_files else AUTO_PROFILE)
    if profile == AUTO_PROFILE and own_files:
        raise t.error(own_files[0], 'must be "" with detector.profile = "auto", which uses the '
                      "bundled profiles' files (name the profile, e.g. \"consumer\", to use "
                      "your own)")
    model, calibration = BUNDLED_PROFILES[FALLBACK_PROFILE if profile == AUTO_PROFILE else profile]
    cfg = DetectorConfig(mode=t.choice("mode", DETECTOR_MODES, "gpsguard"),
                         model=t.path("model", "", bundled=model),
                         calibration=t.path("calibration", "", bundled=calibration),
                         profile=profile)
    t.done()
    return cfg


def _log(t: Table) -> LogConfig:
    cfg = LogConfig(dir=t.path("dir", "/var/log/gpsguard"),
                    max_bytes=t.integer("max_bytes", 10_000_000, 65_536, 10**10),
                    backups=t.integer("backups", 5, 1, 1000),
                    freeze_frame_s=t.number("freeze_frame_s", 10, 0.0, 120.0),
                    level=t.choice("level", LOG_LEVELS, "info", fold_case=True))
    t.done()
    return cfg


def _state(t: Table) -> StateConfig:
    cfg = StateConfig(dir=t.path("dir", "/var/lib/gpsguard"),
                      save_interval_s=t.number("save_interval_s", 60, 0.1, 3600.0))
    t.done()
    return cfg


