"""Config: the example loads, every kind of mistake names its key and file, filters fit."""

from __future__ import annotations

import json
import math
import re
import shutil
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest

from gpsguard.artifacts import bundled_artifacts, bundled_path
from gpsguard.config import (
    EX_CONFIG,
    ConfigError,
    load_config,
)
from gpsguard.runtime.assemble import input_decoder

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "systemd" / "gpsguard.toml"
MINIMAL = '[can]\ninterface = "virtual"\nchannel = "vcan0"\n'

# Lines copied from opendbc's toyota_2017.dbc (the two messages gpsguard needs), plus one
# J1939-style extended frame (29-bit id 0x18FEF1E5, stored with the DBC's bit 31 set).
TOYOTA_DBC = """VERSION ""

BO_ 36 KINEMATICS: 8 XXX
 SG_ ACCEL_Y : 33|10@0+ (0.03589,-18.375) [0|65535] "m/s^2" XXX
 SG_ YAW_RATE : 1|10@0+ (0.244,-125) [0|65535] "deg/s" XXX
 SG_ ACCEL_X : 17|10@0+ (0.03589,-18.375) [0|65535] "m/s^2" XXX

BO_ 180 SPEED: 8 XXX
 SG_ ENCODER : 39|8@0+ (1,0) [0|255] "" XXX
 SG_ CHECKSUM : 63|8@0+ (1,0) [0|255] "" XXX
 SG_ SPEED : 47|16@0+ (0.01,0) [0|250] "km/h" XXX

BO_ 2566844901 EXT_SPEED: 8 XXX
 SG_ WHEEL_SPEED : 8|16@1+ (0.00390625,0) [0|250.996] "km/h" XXX
"""

TOYOTA_CONFIG = """\
[can]
interface = "socketcan"
channel = "can0"
dbc = "toyota_2017.dbc"
[can.speed]
message = "SPEED"
signal = "SPEED"
unit = "km/h"
[can.yaw_rate]
message = "KINEMATICS"
signal = "YAW_RATE"
unit = "deg/s"
positive = "left"
"""


def write_config(folder: Path, text: str, name: str = "gpsguard.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


@pytest.fixture
def toyota(tmp_path: Path) -> Path:
    (tmp_path / "toyota_2017.dbc").write_text(TOYOTA_DBC)
    return write_config(tmp_path, TOYOTA_CONFIG)


def error_for(folder: Path, text: str) -> ConfigError:
    path = write_config(folder, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.path == str(path)
    assert str(info.value).startswith(f"{path}: ")
    return info.value


def test_example_config_loads_with_the_documented_production_values() -> None:
    config = load_config(EXAMPLE)
    assert (config.can.interface, config.can.channel) == ("socketcan", "can0")
    assert config.can.dbc == bundled_path("gpsguard.dbc")
    assert config.gps.port == "/dev/ttyACM0"
    # the receiver chooses the profile; both bundled profiles are loaded for it
    assert config.detector.profile == "auto"
    assert set(config.loaded.detectors) == {"hdd-like", "consumer", "phone"}
    assert config.loaded.detectors["hdd-like"].model_path == bundled_path("model.npz")
    assert config.loaded.detectors["hdd-like"].calibration_path == bundled_path("calibration.json")
    assert config.log.dir == Path("/var/log/gpsguard")
    assert config.state.dir == Path("/var/lib/gpsguard")
    assert config.output.alert_id == 0x5A0 and config.output.status_id == 0x5A1


def test_example_spells_out_the_defaults(tmp_path: Path) -> None:
    example = load_config(EXAMPLE)
    defaults = load_config(write_config(tmp_path, '[can]\nchannel = "can0"\n'))
    assert example.can.speed == defaults.can.speed
    assert example.can.yaw_rate == defaults.can.yaw_rate
    for section in ("gps", "output", "detector", "log", "state"):
        assert getattr(example, section) == getattr(defaults, section), section


def test_every_example_key_is_documented() -> None:
    docs = (ROOT / "docs" / "config.md").read_text()
    data = tomllib.loads(EXAMPLE.read_text())

    def keys(table: dict[str, object], prefix: str = "") -> list[str]:
        out = []
        for name, value in table.items():
            dotted = f"{prefix}{name}"
            out += keys(value, dotted + ".") if isinstance(value, dict) else [dotted]
        return out

    missing = [k for k in keys(data) if f"`{k}`" not in docs]
    assert not missing, f"docs/config.md does not document {missing}"


def test_minimal_config_gets_the_defaults(tmp_path: Path) -> None:
    config = load_config(write_config(tmp_path, MINIMAL))
    assert config.can.bitrate is None
    assert config.can.speed.message == "GPSGUARD_SPEED" and config.can.speed.unit == "km/h"
    assert config.can.yaw_rate.positive == "left"
    assert config.can.speed.stale_after_s == 0.25
    assert (config.gps.baud, config.gps.rate_hz, config.gps.stale_after_s) == (9600, 0, 1.5)
    assert config.output.alert_rate_hz == 10
    assert config.detector.mode == "gpsguard"
    assert (config.log.max_bytes, config.log.backups, config.log.freeze_frame_s) == (10_000_000, 5, 10.0)
    assert config.log.level == "info"


def test_toyota_mapping_loads_and_converts_units(toyota: Path) -> None:
    config = load_config(toyota)
    assert config.can.dbc == toyota.parent / "toyota_2017.dbc"
    assert config.can.speed.mps_per_unit == pytest.approx(1 / 3.6)
    assert config.can.yaw_rate.rps_per_unit == pytest.approx(math.pi / 180)


def test_yaw_positive_right_flips_the_sign(tmp_path: Path) -> None:
    config = load_config(write_config(tmp_path, MINIMAL + '[can.yaw_rate]\npositive = "right"\n'
                                      'unit = "rad/s"\n'))
    assert config.can.yaw_rate.rps_per_unit == -1.0


def test_paths_are_relative_to_the_config_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "etc"
    folder.mkdir()
    shutil.copy(bundled_path("model.npz"), folder / "my-model.npz")
    shutil.copy(bundled_path("calibration.json"), folder / "my-cal.json")
    monkeypatch.chdir(tmp_path)  # somewhere else entirely
    config = load_config(write_config(folder, MINIMAL + '[detector]\nmodel = "my-model.npz"\n'
                                      'calibration = "my-cal.json"\n[log]\ndir = "logs"\n'
                                      '[state]\ndir = "../state"\n'))
    assert config.detector.model == folder / "my-model.npz"
    assert config.detector.calibration == folder / "my-cal.json"
    assert config.log.dir == folder / "logs"
    assert config.state.dir == tmp_path / "state"


def test_bad_enum_message_is_exactly_the_documented_one(tmp_path: Path) -> None:
    exc = error_for(tmp_path, MINIMAL + '[can.speed]\nunit = "kph"\n')
    assert exc.key == "can.speed.unit"
    assert str(exc) == f"{tmp_path / 'gpsguard.toml'}: can.speed.unit: must be one of 'km/h', 'm/s', " \
                       "'mph', got 'kph'"


@pytest.mark.parametrize(("text", "key", "reason"), [
    ('[can]\ninterface = "virtual"\n', "can.channel", "required key is missing"),
    (MINIMAL + '[gps]\nbaud = "9600"\n', "gps.baud", "must be an integer, got '9600' (string)"),
    (MINIMAL + "[log]\nbackups = true\n", "log.backups", "must be an integer, got True"),
    (MINIMAL + "[gps]\nlatency_s = [0.1]\n", "gps.latency_s", "must be a number"),
    (MINIMAL + "[gps]\nlatency_s = nan\n", "gps.latency_s", "must be between -1 and 1"),
    (MINIMAL + "channel_name = 1\n", "can.channel_name", "unknown key"),
    (MINIMAL + "[gps]\nrate = 5\n", "gps.rate", "unknown key"),
    (MINIMAL + "[gpss]\nport = 'x'\n", "gpss", "unknown key"),
    (MINIMAL + "[can.speed]\nmesage = 'SPEED'\n", "can.speed.mesage", "unknown key"),
    ('can = "can0"\n', "can", "must be a table"),
    (MINIMAL + '[can.yaw_rate]\npositive = "clockwise"\n', "can.yaw_rate.positive", "'left', 'right'"),
    (MINIMAL + '[detector]\nmode = "fast"\n', "detector.mode", "'gpsguard', 'paper'"),
    (MINIMAL + '[log]\nlevel = "verbose"\n', "log.level", "must be one of"),
    (MINIMAL.replace("virtual", "vcan"), "can.interface", "unknown python-can interface 'vcan'"),
    (MINIMAL + "[gps]\nrate_hz = 25\n", "gps.rate_hz", "between 0 and 20, got 25"),
    (MINIMAL + "[gps]\nbaud = 9601\n", "gps.baud", "must be one of 4800, 9600"),
    (MINIMAL + "[gps]\nstale_after_s = 0\n", "gps.stale_after_s", "between"),
    (MINIMAL + "[output]\nalert_rate_hz = 0\n", "output.alert_rate_hz", "between 1 and 100"),
    (MINIMAL + "[output]\nalert_id = 0x800\n", "output.alert_id", "between 0 and 2047"),
    (MINIMAL + "[output]\nstatus_id = 0x5A0\n", "output.status_id", "must differ"),
    (MINIMAL + "[output]\nalert_id = 0x5B0\n", "output.alert_id", "input message 'GPSGUARD_SPEED'"),
    (MINIMAL + "[log]\nmax_bytes = 100\n", "log.max_bytes", "between 65536"),
    (MINIMAL + "[log]\nfreeze_frame_s = -1\n", "log.freeze_frame_s", "between 0 and 120"),
    (MINIMAL + '[log]\ndir = ""\n', "log.dir", "must not be empty"),
    (MINIMAL + "[state]\nsave_interval_s = 0\n", "state.save_interval_s", "between 0.1 and 3600"),
    (MINIMAL + '[state]\nsave_interval_s = "1m"\n', "state.save_interval_s", "must be a number"),
    (MINIMAL + "bitrate = 2000000\n", "can.bitrate", "between 5000 and 1000000"),
    (MINIMAL + "hold_s = 0.5\n", "can.hold_s", "between 0 and 0.1, got 0.5"),
    (MINIMAL + '[gps]\nsource = "gpsd://localhost:2947"\nport = "/dev/ttyACM0"\n', "gps.source",
     "cannot be combined with gps.port, which is for a serial port"),
    (MINIMAL + '[gps]\nsource = "gpsd://localhost"\nbaud = 9600\n', "gps.source",
     "cannot be combined with gps.baud"),
    (MINIMAL + '[gps]\nsource = "/dev/ttyUSB0"\n', "gps.source", "a serial port goes in gps.port"),
    (MINIMAL + '[gps]\nsource = "tcp://localhost:2947"\n', "gps.source", 'must be "gpsd://HOST:PORT"'),
    (MINIMAL + '[gps]\nsource = "gpsd://:2947"\n', "gps.source", "got 'gpsd://:2947'"),
    (MINIMAL + '[gps]\nsource = "gpsd://localhost:99999"\n', "gps.source", "out of range"),
    (MINIMAL + '[gps]\nsource = "gpsd://localhost:0"\n', "gps.source", "gpsd://HOST:PORT"),
    (MINIMAL + '[gps]\nsource = "gpsd://localhost:2947/dev/gps0"\n', "gps.source", "gpsd://HOST:PORT"),
    (MINIMAL + '[gps]\nsource = ""\n', "gps.source", "must not be empty"),
    (MINIMAL + "[gps]\nsource = 2947\n", "gps.source", "must be a string"),
])
def test_each_mistake_names_its_key(tmp_path: Path, text: str, key: str, reason: str) -> None:
    exc = error_for(tmp_path, text)
    assert exc.key == key
    assert reason in str(exc)
    assert f": {key}: " in str(exc)


@pytest.mark.parametrize(("source", "host", "port"), [
    ("gpsd://127.0.0.1:2947", "127.0.0.1", 2947),
    ("gpsd://gateway.local", "gateway.local", 2947),
    ("gpsd://[::1]:3000", "::1", 3000),
])
def test_gps_source_reads_gpsd_instead_of_the_serial_port(tmp_path: Path, source: str, host: str,
                                                           port: int) -> None:
    config = load_config(write_config(tmp_path, MINIMAL + f'[gps]\nsource = "{source}"\n'))
    assert config.gps.gpsd is not None
    assert (config.gps.gpsd.host, config.gps.gpsd.port) == (host, port)
    assert config.gps.source_name == source if ":" in source[7:] else f"{source}:2947"


def test_without_gps_source_the_serial_port_is_read(tmp_path: Path) -> None:
    config = load_config(write_config(tmp_path, MINIMAL + '[gps]\nport = "/dev/gps0"\n'))
    assert config.gps.gpsd is None and config.gps.source_name == "/dev/gps0"


def test_malformed_toml_gives_the_line_number(tmp_path: Path) -> None:
    exc = error_for(tmp_path, MINIMAL + "[gps]\nbaud = = 9600\n")
    assert exc.key is None
    assert "invalid TOML" in str(exc)
    assert re.search(r"line 5\b", str(exc)), str(exc)


def test_missing_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read config") as info:
        load_config(tmp_path / "absent.toml")
    assert info.value.key is None


def test_missing_dbc(tmp_path: Path) -> None:
    exc = error_for(tmp_path, MINIMAL + 'dbc = "nope.dbc"\n')
    assert exc.key == "can.dbc"
    assert str(tmp_path / "nope.dbc") in str(exc)


def test_dbc_that_does_not_parse(tmp_path: Path) -> None:
    (tmp_path / "bad.dbc").write_text("BO_ this is not a dbc\n")
    exc = error_for(tmp_path, MINIMAL + 'dbc = "bad.dbc"\n')
    assert exc.key == "can.dbc"
    assert "not a loadable DBC" in str(exc)


def test_unknown_dbc_message_lists_what_the_dbc_has(toyota: Path) -> None:
    exc = error_for(toyota.parent, TOYOTA_CONFIG.replace('"KINEMATICS"', '"KINEMATIC"'))
    assert exc.key == "can.yaw_rate.message"
    assert "'KINEMATIC'" in str(exc) and "KINEMATICS" in str(exc) and "SPEED" in str(exc)


def test_unknown_signal_lists_the_message_signals(toyota: Path) -> None:
    exc = error_for(toyota.parent, TOYOTA_CONFIG.replace('signal = "YAW_RATE"', 'signal = "YAW"'))
    assert exc.key == "can.yaw_rate.signal"
    assert "ACCEL_X" in str(exc) and "ACCEL_Y" in str(exc) and "YAW_RATE" in str(exc)


def test_unreadable_model(tmp_path: Path) -> None:
    (tmp_path / "model.npz").write_bytes(b"not a zip file")
    exc = error_for(tmp_path, MINIMAL + '[detector]\nmodel = "model.npz"\n')
    assert exc.key == "detector.model"
    assert "cannot read model file" in str(exc)


def test_missing_model(tmp_path: Path) -> None:
    exc = error_for(tmp_path, MINIMAL + '[detector]\nmodel = "gone.npz"\n')
    assert exc.key == "detector.model"


@pytest.mark.parametrize(("mutate", "reason"), [
    (lambda d: d["predictors"]["mlp"].update(displacement_threshold_m=-1.0), "must be positive"),
    (lambda d: d.update(format="other"), "'format' must be"),
    (lambda d: d["predictors"].pop("mlp"), "no 'predictors.mlp' section"),
    (lambda d: d["predictors"]["mlp"].update(predictor_identity="mlp-0000"), "but the model is"),
])
def test_bad_calibration(tmp_path: Path, mutate: Callable[[dict[str, Any]], object],
                         reason: str) -> None:
    document = json.loads(bundled_path("calibration.json").read_text())
    mutate(document)
    (tmp_path / "cal.json").write_text(json.dumps(document))
    exc = error_for(tmp_path, MINIMAL + '[detector]\ncalibration = "cal.json"\n')
    assert exc.key == "detector.calibration"
    assert reason in str(exc)


def test_calibration_that_is_not_json(tmp_path: Path) -> None:
    (tmp_path / "cal.json").write_text("{\n  oops\n")
    exc = error_for(tmp_path, MINIMAL + '[detector]\ncalibration = "cal.json"\n')
    assert exc.key == "detector.calibration"
    assert "line 2" in str(exc)


def test_can_filters_are_exactly_the_configured_inputs(toyota: Path) -> None:
    config = load_config(toyota)
    assert sorted(input_decoder(config).filters(), key=lambda f: f["can_id"]) == [
        {"can_id": 36, "can_mask": 0x7FF, "extended": False},
        {"can_id": 180, "can_mask": 0x7FF, "extended": False},
    ]


def test_can_filters_handle_extended_ids_and_shared_messages(toyota: Path) -> None:
    text = TOYOTA_CONFIG.replace('message = "SPEED"\nsignal = "SPEED"',
                                 'message = "EXT_SPEED"\nsignal = "WHEEL_SPEED"')
    text = text.replace('message = "KINEMATICS"', 'message = "EXT_SPEED"').replace(
        'signal = "YAW_RATE"', 'signal = "WHEEL_SPEED"')
    config = load_config(write_config(toyota.parent, text))
    assert input_decoder(config).filters() == [
        {"can_id": 0x18FEF1E5, "can_mask": 0x1FFFFFFF, "extended": True}]


def test_a_bus_with_the_filters_receives_only_the_inputs(toyota: Path) -> None:
    config = load_config(toyota)
    filters = input_decoder(config).filters()
    with can.Bus(interface="virtual", channel="filters-test", receive_own_messages=False,
                 ignore_config=True) as sender, \
            can.Bus(interface="virtual", channel="filters-test", can_filters=filters,
                    ignore_config=True) as receiver:
        for frame_id, extended in ((0x0B5, False), (180, True), (36, False), (180, False)):
            sender.send(can.Message(arbitration_id=frame_id, is_extended_id=extended, data=b"\0" * 8))
        got = [receiver.recv(timeout=1.0) for _ in range(2)]
        assert [(m.arbitration_id, m.is_extended_id) for m in got if m] == [(36, False), (180, False)]
        assert receiver.recv(timeout=0.0) is None


def test_bus_kwargs_pass_the_bitrate_only_where_the_interface_takes_it(toyota: Path) -> None:
    config = load_config(write_config(toyota.parent, TOYOTA_CONFIG.replace(
        'channel = "can0"', 'channel = "can0"\nbitrate = 500000')))
    assert config.can.bitrate == 500000
    assert config.can.bus_kwargs() == {"interface": "socketcan", "channel": "can0",
                                       "ignore_config": True}
    pcan = load_config(write_config(toyota.parent, TOYOTA_CONFIG.replace(
        'interface = "socketcan"\nchannel = "can0"',
        'interface = "pcan"\nchannel = "PCAN_USBBUS1"\nbitrate = 500000')))
    assert pcan.can.bus_kwargs()["bitrate"] == 500000


def test_ex_config_is_sysexits_78() -> None:
    assert EX_CONFIG == 78


def test_auto_is_the_default_and_loads_every_bundled_profile(tmp_path: Path) -> None:
    config = load_config(write_config(tmp_path, MINIMAL))
    assert config.detector.profile == "auto" and config.detector.auto
    detectors = config.loaded.detectors
    assert {p: (d.model_path.name, d.calibration_path.name) for p, d in detectors.items()} == {
        "hdd-like": ("model.npz", "calibration.json"),
        "consumer": ("model-consumer.npz", "calibration-consumer.json"),
        "phone": ("model-phone.npz", "calibration-phone.json")}
    # until the receiver has chosen, the daemon is built with the noisier profile's files
    assert config.loaded.initial == "consumer"
    assert config.loaded.model is detectors["consumer"].model


@pytest.mark.parametrize("profile", ["hdd-like", "consumer", "phone"])
def test_a_named_profile_loads_its_bundled_files(tmp_path: Path, profile: str) -> None:
    config = load_config(write_config(tmp_path, MINIMAL + f'[detector]\nprofile = "{profile}"\n'))
    model, calibration = bundled_artifacts(profile)
    assert (config.detector.profile, config.detector.auto) == (profile, False)
    assert (config.detector.model, config.detector.calibration) == (model, calibration)


def test_auto_takes_no_files_of_the_users_own(tmp_path: Path) -> None:
    exc = error_for(tmp_path, MINIMAL + '[detector]\nprofile = "auto"\nmodel = "my.npz"\n')
    assert exc.key == "detector.model" and 'with detector.profile = "auto"' in str(exc)


def test_a_config_naming_its_own_calibration_keeps_the_profile_it_had_before_auto(
        tmp_path: Path) -> None:
    (tmp_path / "mine.json").write_bytes(bundled_path("calibration.json").read_bytes())
    config = load_config(write_config(tmp_path, MINIMAL + '[detector]\ncalibration = "mine.json"\n'))
    assert config.detector.profile == "hdd-like" and not config.detector.auto
    assert config.detector.model == bundled_path("model.npz")
    assert list(config.loaded.detectors) == ["hdd-like"]
