"""Displacement predictors: the paper's MLP (numpy inference) and physics dead reckoning.

Both map predictor windows — (n, 40) inputs from ``motion.py`` — to the displacement over
each window, in metres, in the body frame at the window's start (x forward, y left). The
reference in ``reference.py`` rotates that into east/north. Predicting in the body frame
keeps the network's job to the part that is hard (speed, lag and turn geometry) instead of
also learning a rotation, and keeps its inputs independent of the GPS.

Models travel as named plain arrays (``gpsguard.artifacts`` reads and writes them as .npz
without pickle); every array is checked for shape, dtype and finiteness before use, so a
bad file fails at start-up, loudly.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.align import GRID_HZ, WINDOW_SAMPLES
from gpsguard.core.motion import FEATURE_ORDER, FEATURES_PER_SAMPLE
from gpsguard.errors import BadInputError

N_INPUTS = WINDOW_SAMPLES * FEATURES_PER_SAMPLE
LAYER_SIZES = (N_INPUTS, 40, 40, 20, 2)
"""Input, then the paper's dense layers 40-40-20-2 (tanh, tanh, tanh, linear)."""
MODEL_FORMAT = "gpsguard-mlp-1"


class ModelFileError(BadInputError):
    """A model file is missing, unreadable or not a gpsguard model."""


class Predictor(Protocol):
    """Anything that predicts body-frame window displacements from window features."""

    name: str

    def predict_body(self, features: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n, 40) features → (n, 2) displacement in metres (x forward, y left)."""
        ...


class DeadReckoningPredictor:
    """Σ v·dt·(cos ψ, sin ψ) over the window: the physics the MLP has to learn."""

    name = "dead-reckoning"
    identity = "dead-reckoning"

    def predict_body(self, features: NDArray[np.float64]) -> NDArray[np.float64]:
        f = features.reshape(features.shape[0], WINDOW_SAMPLES, FEATURES_PER_SAMPLE)
        step = f[:, :, 0] * f[:, :, 3]
        return np.stack([(step * f[:, :, 1]).sum(axis=1), (step * f[:, :, 2]).sum(axis=1)],
                        axis=1)


@dataclass
class MlpPredictor:
    """The paper's MLP, run with numpy. Weights and normalisation come from one .npz."""

    weights: list[NDArray[np.float64]]
    biases: list[NDArray[np.float64]]
    input_mean: NDArray[np.float64]
    input_std: NDArray[np.float64]
    output_mean: NDArray[np.float64]
    output_std: NDArray[np.float64]
    metadata: dict[str, Any] = field(default_factory=dict)
    identity: str = "untrained"
    name: str = "mlp"

    def predict_body(self, features: NDArray[np.float64]) -> NDArray[np.float64]:
        h = (np.asarray(features, dtype=np.float64) - self.input_mean) / self.input_std
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + b
            if i < last:
                h = np.tanh(h)
        return h * self.output_std + self.output_mean

    def to_arrays(self) -> dict[str, NDArray[Any]]:
        """The model as named plain arrays (what the .npz file holds); sets ``identity``."""
        arrays = self._arrays()
        self.identity = _identity(arrays)
        return arrays

    @classmethod
    def from_arrays(cls, arrays: dict[str, NDArray[Any]], where: str) -> MlpPredictor:
        """Validate and build from named arrays; ``where`` names the source in errors."""
        return cls._from_arrays(arrays, where)

    def _arrays(self) -> dict[str, NDArray[Any]]:
        arrays: dict[str, NDArray[Any]] = {
            "format": np.array(MODEL_FORMAT),
            "feature_order": np.array(FEATURE_ORDER),
            "sample_rate_hz": np.array(GRID_HZ, dtype=np.int64),
            "window_samples": np.array(WINDOW_SAMPLES, dtype=np.int64),
            "input_mean": self.input_mean, "input_std": self.input_std,
            "output_mean": self.output_mean, "output_std": self.output_std,
            "metadata_json": np.array(json.dumps(self.metadata, sort_keys=True)),
        }
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            arrays[f"w{i}"] = w
            arrays[f"b{i}"] = b
        return arrays

    @classmethod
    def _from_arrays(cls, arrays: dict[str, NDArray[Any]], where: str) -> MlpPredictor:
        def need(key: str) -> NDArray[Any]:
            if key not in arrays:
                raise ModelFileError(f"{where}: model file has no '{key}' array")
            return arrays[key]

        if _text(need("format"), "format", where) != MODEL_FORMAT:
            raise ModelFileError(f"{where}: 'format' is {_text(need('format'), 'format', where)!r}, "
                                 f"expected {MODEL_FORMAT!r}")
        order = need("feature_order")
        if order.dtype.kind != "U" or order.ndim != 1 or tuple(str(x) for x in order) != FEATURE_ORDER:
            raise ModelFileError(f"{where}: 'feature_order' is {order.tolist()!r}, "
                                 f"this runtime computes {list(FEATURE_ORDER)}")
        for key, expected in (("sample_rate_hz", GRID_HZ), ("window_samples", WINDOW_SAMPLES)):
            value = need(key)
            if value.dtype.kind not in "iu" or value.shape != () or int(value) != expected:
                raise ModelFileError(f"{where}: '{key}' is {value.tolist()!r} ({value.dtype}), "
                                     f"expected the integer {expected}")
        weights, biases = [], []
        for i in range(len(LAYER_SIZES) - 1):
            shape_w = (LAYER_SIZES[i], LAYER_SIZES[i + 1])
            weights.append(_checked(need(f"w{i}"), shape_w, f"w{i}", where))
            biases.append(_checked(need(f"b{i}"), (LAYER_SIZES[i + 1],), f"b{i}", where))
        std_in = _checked(need("input_std"), (N_INPUTS,), "input_std", where)
        std_out = _checked(need("output_std"), (2,), "output_std", where)
        for key, std in (("input_std", std_in), ("output_std", std_out)):
            if np.any(std <= 0):
                raise ModelFileError(f"{where}: '{key}': normalisation scales must be positive")
        try:
            metadata = json.loads(_text(need("metadata_json"), "metadata_json", where))
        except ValueError as exc:  # JSONDecodeError, or a number too long to convert
            raise ModelFileError(f"{where}: 'metadata_json' is not JSON: {exc}") from exc
        if not isinstance(metadata, dict):
            raise ModelFileError(f"{where}: 'metadata_json' must be a JSON object, "
                                 f"got {type(metadata).__name__}")
        return cls(weights=weights, biases=biases,
                   input_mean=_checked(need("input_mean"), (N_INPUTS,), "input_mean", where),
                   input_std=std_in,
                   output_mean=_checked(need("output_mean"), (2,), "output_mean", where),
                   output_std=std_out, metadata=metadata, identity=_identity(arrays))


def _text(array: NDArray[Any], key: str, where: str) -> str:
    """A 0-d unicode array's string (``format``, ``metadata_json``)."""
    if array.dtype.kind != "U" or array.shape != ():
        raise ModelFileError(f"{where}: '{key}' must be a text scalar, got dtype {array.dtype} "
                             f"shape {array.shape}")
    return str(array)


def _checked(array: NDArray[Any], shape: tuple[int, ...], key: str,
             where: str) -> NDArray[np.float64]:
    if array.dtype.kind != "f":
        raise ModelFileError(f"{where}: '{key}' has dtype {array.dtype}, expected float")
    if array.shape != shape:
        raise ModelFileError(f"{where}: '{key}' has shape {array.shape}, expected {shape}")
    if not np.all(np.isfinite(array)):
        raise ModelFileError(f"{where}: '{key}' holds NaN or infinity")
    return array.astype(np.float64)


def _identity(arrays: dict[str, NDArray[Any]]) -> str:
    digest = hashlib.sha256()
    for key in sorted(arrays):
        if key == "metadata_json":
            continue
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(arrays[key]).tobytes())
    return "mlp-" + digest.hexdigest()[:16]
