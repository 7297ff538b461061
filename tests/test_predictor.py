"""Predictors: numpy inference matches torch, model files round-trip and fail loudly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gpsguard.artifacts import bundled_path, load_model, save_model
from gpsguard.core.motion import MotionFrontEnd
from gpsguard.core.predictor import DeadReckoningPredictor, MlpPredictor, ModelFileError


def real_features(n_epochs: int = 300) -> np.ndarray:
    from gpsguard_tools.prepare import prepare_drive
    from gpsguard_tools.synth import synthesize_drive

    drive = prepare_drive(synthesize_drive(7, 4.0))
    moving = [m for m in drive.motions if m is not None and m.speed_mps > 5.0]
    return np.concatenate([m.features for m in moving[:n_epochs]])


def test_numpy_inference_matches_torch_to_1e5() -> None:
    pytest.importorskip("torch")
    from gpsguard_tools.train import torch_forward

    model = load_model(bundled_path("model.npz"))
    x = real_features()
    # the same weights through torch's own layers (float64, as the runtime computes)
    np.testing.assert_allclose(model.predict_body(x), torch_forward(model, x), atol=1e-5, rtol=0)


def test_numpy_inference_matches_the_float32_training_network_to_a_tenth_of_a_mm() -> None:
    torch = pytest.importorskip("torch")
    model = load_model(bundled_path("model.npz"))
    x = real_features()
    layers = []
    for i, w in enumerate(model.weights):
        layers.append(torch.nn.Linear(*w.shape))
        if i < len(model.weights) - 1:
            layers.append(torch.nn.Tanh())
    net = torch.nn.Sequential(*layers)
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for lin, w, b in zip(linears, model.weights, model.biases, strict=True):
            lin.weight.copy_(torch.tensor(w.T))
            lin.bias.copy_(torch.tensor(b))
        z = torch.tensor((x - model.input_mean) / model.input_std, dtype=torch.float32)
        expected = net(z).double().numpy() * model.output_std + model.output_mean
    # float32 rounding inside the training network is of order 1e-5 m; 1e-4 m is 0.1 mm
    np.testing.assert_allclose(model.predict_body(x), expected, atol=1e-4, rtol=0)


def test_bundled_model_beats_nothing_and_tracks_dead_reckoning() -> None:
    model = load_model(bundled_path("model.npz"))
    x = real_features()
    dr = DeadReckoningPredictor().predict_body(x)
    err = np.abs(model.predict_body(x) - dr).max()
    # the MLP learnt the same physics, within a few centimetres per 0.1 s window
    assert err < 0.1
    assert np.abs(dr).max() > 1.0  # the windows really move


def test_dead_reckoning_is_exact_for_a_constant_turn() -> None:
    fe = MotionFrontEnd()
    speed = np.full(10, 10.0)
    yaw = np.full(10, 0.5)  # rad/s, left
    motion = fe.process(speed, yaw)
    disp = DeadReckoningPredictor().predict_body(motion.features)[0]
    # arc of 1 m at 0.5 rad/s for 0.1 s: chord ≈ (sin(0.05)/0.5*10, (1-cos(0.05))/0.5*10)
    assert disp == pytest.approx([np.sin(0.05) / 0.05, (1 - np.cos(0.05)) / 0.05], abs=1e-4)


def test_model_file_round_trips(tmp_path: Path) -> None:
    model = load_model(bundled_path("model.npz"))
    identity = save_model(model, tmp_path / "m.npz")
    again = load_model(tmp_path / "m.npz")
    assert again.identity == identity == model.identity
    x = real_features(20)
    np.testing.assert_array_equal(again.predict_body(x), model.predict_body(x))


def _rewrite(tmp_path: Path, **changes: object) -> Path:
    with np.load(bundled_path("model.npz"), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays.update(changes)  # type: ignore[arg-type]
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)  # type: ignore[arg-type]
    return path


@pytest.mark.parametrize(("change", "message"), [
    ({"w1": np.zeros((40, 39))}, "'w1' has shape"),
    ({"b0": np.zeros(40, dtype=np.int32)}, "'b0' has dtype"),
    ({"w2": np.full((40, 20), np.nan)}, "'w2' holds NaN"),
    ({"feature_order": np.array(["speed_mps", "sin_psi", "cos_psi", "dt_s"])}, "feature_order"),
    ({"sample_rate_hz": np.array(50)}, "'sample_rate_hz' is 50"),
    ({"input_std": np.zeros(40)}, "must be positive"),
])
def test_bad_model_files_fail_with_the_key_named(tmp_path: Path, change: dict[str, object],
                                                 message: str) -> None:
    with pytest.raises(ModelFileError, match=message):
        load_model(_rewrite(tmp_path, **change))


def test_a_pickled_array_is_refused(tmp_path: Path) -> None:
    path = _rewrite(tmp_path, w0=np.array([{"evil": 1}], dtype=object))
    with pytest.raises(ModelFileError, match="cannot read"):
        load_model(path)


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="nope.npz"):
        load_model(tmp_path / "nope.npz")


def test_untrained_identity_differs_per_weights() -> None:
    rng = np.random.default_rng(0)
    sizes = (40, 40, 40, 20, 2)

    def make() -> MlpPredictor:
        return MlpPredictor([rng.normal(size=(a, b)) for a, b in zip(sizes, sizes[1:], strict=False)],
                            [rng.normal(size=b) for b in sizes[1:]], np.zeros(40), np.ones(40),
                            np.zeros(2), np.ones(2))
    a, b = make(), make()
    a.to_arrays()
    b.to_arrays()
    assert a.identity != b.identity
