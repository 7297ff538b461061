"""Bad config, model and calibration files: every malformed field is exit 78 with the key named.

Each key of the shipped ``systemd/gpsguard.toml`` and of the test configs (plus each key of
docs/config.md a file leaves out) is corrupted in turn
(wrong type, out of range, control characters, missing), written back as TOML and loaded;
``gpsguard run`` is run in-process on every failing file (it exits before opening anything).
The model .npz and the calibration JSON are fuzzed field by field, then byte by byte.
See docs/reliability.md, "Bad input".
"""

from __future__ import annotations

import copy
import json
import math
import random
import re
import shutil
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gpsguard import cli
from gpsguard.artifacts import bundled_path, load_calibration, load_model
from gpsguard.config import EX_CONFIG, ConfigError, load_config

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).parent / "data"
SHIPPED = ROOT / "systemd" / "gpsguard.toml"
TOYOTA = DATA / "toyota.toml"
SERVICE_TEST = """
[can]
interface = "virtual"
channel = "svc-test"
[gps]
port = "/dev/null"
[log]
dir = "log"
[state]
dir = "state"
"""
BUNDLED_PATHS = frozenset({"can.dbc", "detector.model", "detector.calibration"})
"""String keys where "" is valid: it means the file bundled with the package."""
FREE_STRINGS = frozenset({"can.channel", "gps.port", "log.dir", "state.dir"})
"""String keys that take any non-empty text (a different channel or folder is still valid)."""


def to_toml(data: dict[str, Any]) -> str:
    """Enough of a TOML writer for config files: scalars, arrays and nested tables."""
    lines: list[str] = []

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        if isinstance(v, int):
            return str(v)
        if isinstance(v, str):
            return json.dumps(v)  # a JSON string is a TOML basic string (\\uXXXX escapes included)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{json.dumps(k)} = {value(x)}" for k, x in v.items()) + "}"
        raise TypeError(v)

    def table(prefix: str, t: dict[str, Any]) -> None:
        scalars = {k: v for k, v in t.items() if not isinstance(v, dict)}
        subtables = {k: v for k, v in t.items() if k not in scalars}
        if prefix:
            lines.append(f"[{prefix}]")
        lines.extend(f"{json.dumps(k)} = {value(v)}" for k, v in scalars.items())
        for k, v in subtables.items():
            table(f"{prefix}.{k}" if prefix else k, v)

    table("", data)
    return "\n".join(lines) + "\n"


def leaves(data: dict[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key, v in data.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if isinstance(v, dict):
            yield from leaves(v, dotted)
        else:
            yield dotted, v


def with_value(data: dict[str, Any], dotted: str, v: Any, create: bool = False) -> dict[str, Any]:
    out = copy.deepcopy(data)
    *parents, last = dotted.split(".")
    node = out
    for name in parents:
        node = node.setdefault(name, {}) if create else node[name]
    if v is MISSING:
        del node[last]
    else:
        node[last] = v
    return out


MISSING = object()


def corruptions(key: str, good: Any) -> Iterator[tuple[str, Any, bool]]:
    """(label, bad value, must fail) for one key; MISSING deletes it."""
    wrong_types: list[Any] = [True, [good], {"x": 1}]
    if isinstance(good, str):
        yield from ((f"type {v!r}", v, True) for v in [*wrong_types, 1, 1.5])
        yield "control character", good[:3] + "\x00" + good[3:], True
        yield "newline", good + "\nforged = 1", True
        yield "empty", "", key not in BUNDLED_PATHS
        if key not in FREE_STRINGS:
            yield "unknown name", "no-such-thing" + (".npz" if "model" in key else ""), True
    else:
        yield from ((f"type {v!r}", v, True) for v in [*wrong_types, "1", str(good)])
        for v in (-1, -(10**30), 10**30, math.nan, math.inf, -math.inf, 0.5):
            yield f"value {v!r}", v, None  # type: ignore[misc]
    yield "missing", MISSING, key == "can.channel"


def config_files(tmp_path: Path) -> dict[str, Path]:
    """The three configs as files in ``tmp_path`` (their relative DBC and folders copied along)."""
    (tmp_path / "comma2k19-rav4").mkdir()
    shutil.copy(DATA / "comma2k19-rav4" / "toyota_subset.dbc", tmp_path / "comma2k19-rav4")
    files = {"shipped": SHIPPED.read_text(), "toyota": TOYOTA.read_text(), "service": SERVICE_TEST}
    out = {}
    for name, text in files.items():
        out[name] = tmp_path / f"{name}.toml"
        out[name].write_text(text)
    return out


DEPENDENT = {"can.dbc": ("can.speed.message", "can.yaw_rate.message")}
"""Another DBC (the bundled one for "") is a valid file without the configured messages."""


def names(reported: str, corrupted: str) -> bool:
    """The error names the corrupted key, a key under it, or the key that depends on it."""
    return (reported == corrupted or reported.startswith(corrupted + ".")
            or reported in DEPENDENT.get(corrupted, ()))


def expect_error_naming(path: Path, key: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.key is not None and names(info.value.key, key), (key, str(info.value))
    return info.value


def documented_keys() -> list[str]:
    """Every key of the tables in docs/config.md, e.g. ``can.speed.unit``."""
    text = (ROOT / "docs" / "config.md").read_text()
    return re.findall(r"^\| `([a-z_]+(?:\.[a-z_]+)+)` \|", text, flags=re.MULTILINE)


def with_documented_keys(good: dict[str, Any], path: Path) -> dict[str, Any]:
    """``good`` plus each documented key it leaves out, at the value the loaded config has."""
    config = load_config(path)
    present = {key for key, _ in leaves(good)}
    for key in documented_keys():
        if key in present:
            continue
        value: Any = config
        for name in key.split("."):
            value = getattr(value, name, None)  # None: a documented key the Config spells otherwise
        if isinstance(value, bool | int | float | str):
            good = with_value(good, key, value, create=True)
    return good


def test_every_key_of_every_config_corrupted_in_turn_exits_78_naming_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tried = failed = 0
    for name, path in config_files(tmp_path).items():
        good = with_documented_keys(tomllib.loads(path.read_text()), path)
        load_config(path)  # the uncorrupted file loads
        for key, value in leaves(good):
            for label, bad, must_fail in corruptions(key, value):
                bad_path = tmp_path / f"{name}-bad.toml"
                bad_path.write_text(to_toml(with_value(good, key, bad)))
                tried += 1
                try:
                    load_config(bad_path)
                except ConfigError as exc:
                    assert exc.key is not None and names(exc.key, key), (name, key, label, str(exc))
                    failed += 1
                    capsys.readouterr()
                    assert cli.main(["run", "--config", str(bad_path)]) == EX_CONFIG
                    err = capsys.readouterr().err.strip().splitlines()
                    assert len(err) == 1 and str(bad_path) in err[0] and f": {exc.key}: " in err[0], err
                    continue
                assert must_fail is not True, (name, key, label, "was accepted")
    print(f"config corruptions tried {tried}, rejected {failed}")
    assert tried > 250 and failed > 200


@pytest.mark.parametrize("table", ["can", "can.speed", "can.yaw_rate", "gps", "output", "detector",
                                   "log", "state"])
def test_a_table_given_as_a_value_names_the_table(tmp_path: Path, table: str) -> None:
    good = tomllib.loads(SHIPPED.read_text())
    for bad in ("x", 1, [1]):
        path = tmp_path / "bad.toml"
        path.write_text(to_toml(with_value(good, table, bad)))
        assert expect_error_naming(path, table).key == table


def test_control_characters_in_a_path_are_refused_not_left_for_the_runtime(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(SERVICE_TEST.replace('dir = "log"', 'dir = "log\\u0000evil"'))
    exc = expect_error_naming(path, "log.dir")
    assert "control characters" in str(exc)


# --- model .npz ---------------------------------------------------------------------------

def bundled_arrays() -> dict[str, np.ndarray]:
    with np.load(bundled_path("model.npz"), allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


ODD_ARRAYS: list[np.ndarray] = [
    np.array(1), np.array([1, 2]), np.array("text"), np.array([]), np.zeros((2, 2)), np.array(b"bytes"),
    np.array(1.5), np.array(True), np.array(1 + 2j), np.array(-1), np.array(2**62),
    np.array(["speed_mps"]), np.full((40, 40), np.inf), np.full((40,), np.nan), np.zeros((40, 40, 1)),
    np.zeros(40, dtype=np.int32), np.zeros((0, 40)), np.array("[1, 2]"), np.array("{"),
]


def test_every_array_of_the_model_replaced_by_odd_ones_is_a_clear_error(tmp_path: Path) -> None:
    arrays = bundled_arrays()
    path = tmp_path / "m.npz"
    tried = 0
    for key in arrays:
        for odd in [*ODD_ARRAYS, None]:
            changed = {k: v for k, v in arrays.items() if k != key}
            if odd is not None:
                if odd.shape == arrays[key].shape and odd.dtype.kind == "f" == arrays[key].dtype.kind \
                        and np.all(np.isfinite(odd)) and "std" not in key:
                    continue  # a valid value for this key (zero weights)
                changed[key] = odd
            np.savez(path, **changed)  # type: ignore[arg-type]
            tried += 1
            with pytest.raises(ValueError, match=f"'{key}'|{key}") as info:
                load_model(path)
            assert type(info.value).__name__ == "ModelFileError", (key, odd, info.value)
    print(f"model array substitutions tried {tried}")
    assert tried > 300


def test_object_arrays_are_never_unpickled(tmp_path: Path) -> None:
    arrays = bundled_arrays()
    for key in ("w0", "metadata_json", "format"):
        np.savez(tmp_path / "m.npz", **{**arrays, key: np.array([{"evil": 1}], dtype=object)})  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="cannot read model file.*allow_pickle=False"):
            load_model(tmp_path / "m.npz")


@pytest.mark.parametrize("content, what", [
    (b"", "empty file"),
    (np.zeros(3).tobytes(), "raw bytes"),
    (b"PK\x03\x04" + b"\x00" * 40, "a zip header only"),
], ids=["empty", "raw", "zip-header"])
def test_files_that_are_no_npz_archive_are_a_clear_error(tmp_path: Path, content: bytes, what: str) -> None:
    (tmp_path / "m.npz").write_bytes(content)
    with pytest.raises(ValueError, match="cannot read model file"):
        load_model(tmp_path / "m.npz")


def test_a_single_npy_array_is_not_a_model(tmp_path: Path) -> None:
    np.save(tmp_path / "m.npy", np.zeros(3))
    with pytest.raises(ValueError, match=r"m\.npy: cannot read model file: not a gpsguard model \(\.npz"):
        load_model(tmp_path / "m.npy")


def test_every_truncation_and_seeded_byte_flips_of_the_model_fail_cleanly_or_load_the_same(
        tmp_path: Path) -> None:
    good = bundled_path("model.npz").read_bytes()
    reference = load_model(bundled_path("model.npz"))
    path = tmp_path / "m.npz"
    rng = random.Random(20261214)
    cuts = sorted({*range(0, len(good), 97), len(good) - 1})
    flips = [sorted(rng.sample(range(len(good)), rng.randint(1, 4))) for _ in range(300)]
    loaded = 0
    for case in [("cut", c) for c in cuts] + [("flip", f) for f in flips]:
        data = bytearray(good[:case[1]] if case[0] == "cut" else good)
        if case[0] == "flip":
            for i in case[1]:  # type: ignore[union-attr]
                data[i] ^= 0xFF
        path.write_bytes(bytes(data))
        try:
            model = load_model(path)
        except ValueError as exc:
            assert type(exc).__name__ == "ModelFileError", (case, exc)
            continue
        loaded += 1  # a flip in bytes no one reads (zip comments, padding): same weights, or refused
        x = np.zeros((1, 40))
        np.testing.assert_array_equal(model.predict_body(x), reference.predict_body(x))
    print(f"model truncations {len(cuts)}, byte-flip variants {len(flips)}, loaded unchanged {loaded}")
    assert loaded < len(flips) // 2


# --- calibration JSON ---------------------------------------------------------------------

CALIBRATION_FIELDS = ("displacement_threshold_m", "speed_threshold_mps", "mu0_m", "sigma0_m", "n0",
                      "epsilon_sigmas", "moving_speed_mps", "standstill_threshold_m",
                      "standstill_motion_threshold_m")
ODD_VALUES: list[Any] = [None, True, False, "1.0", "", [], {}, [1.0], -1, -1e-300, math.nan, math.inf,
                         -math.inf, 10**400, -(10**400), 2.5, 0]


def calibration_document() -> dict[str, Any]:
    document: dict[str, Any] = json.loads(bundled_path("calibration.json").read_text())
    return document


def load_calibration_text(tmp_path: Path, text: str) -> object:
    path = tmp_path / "c.json"
    path.write_text(text)
    return load_calibration(path, load_model(bundled_path("model.npz")))


def is_valid(field: str, value: Any) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    if field == "n0":
        return isinstance(value, int) and 2 <= value <= 2**53
    if not -1e308 <= value <= 1e308:
        return False
    if field in ("mu0_m", "moving_speed_mps"):
        return value >= 0
    return value > 0


def test_each_calibration_field_set_to_each_odd_value_is_refused_naming_it_or_accepted_if_valid(
        tmp_path: Path) -> None:
    model = load_model(bundled_path("model.npz"))
    path = tmp_path / "c.json"
    tried = 0
    for field in CALIBRATION_FIELDS:
        for value in [*ODD_VALUES, MISSING]:
            document = calibration_document()
            if value is MISSING:
                del document["predictors"]["mlp"][field]
            else:
                document["predictors"]["mlp"][field] = value
            path.write_text(json.dumps(document))  # NaN and inf as the JSON extensions Python reads
            tried += 1
            has_default = field in ("epsilon_sigmas", "moving_speed_mps", "standstill_threshold_m",
                                    "standstill_motion_threshold_m")
            if (value is MISSING and has_default) or (value is not MISSING and is_valid(field, value)):
                load_calibration(path, model)
                continue
            with pytest.raises(ValueError, match=f"predictors.mlp.*{field}") as info:
                load_calibration(path, model)
            assert type(info.value).__name__ == "CalibrationFileError", (field, value, info.value)
    print(f"calibration field variants tried {tried}")


@pytest.mark.parametrize("text", ["", "[]", "null", "1", "\"x\"", "1" * 5000, '{"format": 1}',
                                  '{"format": "gpsguard-calibration-1"}',
                                  '{"format": "gpsguard-calibration-1", "predictors": []}',
                                  '{"format": "gpsguard-calibration-1", "predictors": {"mlp": 1}}',
                                  '{"format": "gpsguard-calibration-1", "predictors": {"mlp": []}}'])
def test_malformed_calibration_documents_are_a_clear_error(tmp_path: Path, text: str) -> None:
    with pytest.raises(ValueError) as info:
        load_calibration_text(tmp_path, text)
    assert type(info.value).__name__ == "CalibrationFileError", info.value


def test_a_calibration_that_is_not_utf8_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "c.json").write_bytes(b"\xff\xfe{}")
    with pytest.raises(ValueError, match="not UTF-8") as info:
        load_calibration(tmp_path / "c.json", load_model(bundled_path("model.npz")))
    assert type(info.value).__name__ == "CalibrationFileError"


@settings(max_examples=300, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=400) | st.text(max_size=400).map(str.encode))
def test_arbitrary_bytes_as_calibration_never_escape_as_another_error(tmp_path: Path, data: bytes) -> None:
    (tmp_path / "c.json").write_bytes(data)
    try:
        load_calibration(tmp_path / "c.json", MODEL)
    except ValueError as exc:
        assert type(exc).__name__ == "CalibrationFileError", exc


MODEL = load_model(bundled_path("model.npz"))
