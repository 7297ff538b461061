"""Throughput of the streaming detection core, fed from arrays: numpy against torch per window.

The loop is the daemon's (``runtime.pipeline.LivePipeline``): per 0.1 s epoch the motion front
end on that epoch's 10 grid samples of speed and yaw rate, the predictor on its one window,
and the monitor with the epoch's fix. No I/O and one thread, so the figure is the core's
alone. The torch loop is the same loop with the MLP run as the paper's code would run it:
an ``nn.Sequential`` in float32 under ``torch.no_grad()``, one window per call.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.artifacts import bundled_path, load_calibration, load_consistency, load_model
from gpsguard.core.align import GRID_DT_S, GRID_HZ, WINDOW_SAMPLES, interpolate_on_grid
from gpsguard.core.build import build_monitor
from gpsguard.core.detector import Calibration
from gpsguard.core.epoch import PredictBody, run_epoch
from gpsguard.core.monitor import GpsFix, Monitor
from gpsguard.core.motion import EpochMotion, MotionFrontEnd
from gpsguard.core.predictor import MlpPredictor
from gpsguard_tools.drive import Drive
from gpsguard_tools.prepare import EPOCH_S, KMH_TO_MPS, MAX_SENSOR_GAP_S, epoch_fixes, prepare_drive

TORCH_TOLERANCE_M = 1e-4
"""float32 against float64 inference: the two predictors must agree to a tenth of a mm."""


@dataclass
class StreamInputs:
    """One drive as the daemon's core sees it: per epoch 10 grid samples and maybe a fix."""

    speed_mps: NDArray[np.float64]
    """(n_epochs, 10) speedometer on the grid."""
    yaw_rate_rps: NDArray[np.float64]
    """(n_epochs, 10) yaw rate on the grid, rad/s, positive left."""
    valid: NDArray[np.bool_]
    """(n_epochs,) both signals fresh over the whole epoch."""
    fixes: list[GpsFix | None]

    @property
    def n_epochs(self) -> int:
        return int(self.valid.size)

    @property
    def duration_s(self) -> float:
        return self.n_epochs * EPOCH_S


def stream_inputs(drive: Drive) -> StreamInputs:
    """Grid samples and fixes of ``drive``, on the grid ``prepare_drive`` cuts it into."""
    prepared = prepare_drive(drive)
    n = prepared.epoch_t_s.size
    grid_t = np.asarray(prepared.t0_s + GRID_DT_S * (np.arange(n * WINDOW_SAMPLES) + 0.5),
                        dtype=np.float64)
    speed, ok_v = interpolate_on_grid(drive.speed_t_s, drive.speed_kmh * KMH_TO_MPS, grid_t,
                                      MAX_SENSOR_GAP_S)
    yaw, ok_w = interpolate_on_grid(drive.yaw_t_s, -np.radians(drive.yaw_rate_dps_cw), grid_t,
                                    MAX_SENSOR_GAP_S)
    valid = np.asarray((ok_v & ok_w).reshape(n, WINDOW_SAMPLES).all(axis=1))
    fixes = epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m)
    return StreamInputs(speed.reshape(n, WINDOW_SAMPLES), yaw.reshape(n, WINDOW_SAMPLES), valid,
                        fixes)


def _monitor(calibration: Calibration) -> Monitor:
    """The daemon's monitor on ``calibration``, with the bundled MLP section's consistency
    limits."""
    consistency = load_consistency(bundled_path("calibration.json"),
                                   load_model(bundled_path("model.npz")))
    return build_monitor(calibration, "gpsguard", consistency)


def _motions(inputs: StreamInputs) -> Iterator[tuple[int, EpochMotion | None]]:
    """The front end over ``inputs``, epoch by epoch (None: a stale CAN signal)."""
    front_end = MotionFrontEnd()
    for k in range(inputs.n_epochs):
        yield k, (front_end.process(inputs.speed_mps[k], inputs.yaw_rate_rps[k])
                  if inputs.valid[k] else None)


def stream(inputs: StreamInputs, predict_body: PredictBody, calibration: Calibration) -> int:
    """The daemon's per-epoch loop over ``inputs``; returns the number of flagged epochs."""
    monitor = _monitor(calibration)
    flagged = 0
    for k, motion in _motions(inputs):
        verdict = run_epoch(monitor, motion, predict_body, inputs.fixes[k])
        if verdict is not None and verdict.anomalous:
            flagged += 1
    return flagged


class TorchWindowPredictor:
    """The bundled MLP as a float32 torch ``nn.Sequential``, one window per call."""

    def __init__(self, mlp: MlpPredictor) -> None:
        import torch

        from gpsguard_tools.train import _network

        self._torch = torch
        self.net = _network(torch).eval()
        linears = [m for m in self.net if hasattr(m, "weight")]
        with torch.no_grad():
            for layer, w, b in zip(linears, mlp.weights, mlp.biases, strict=True):
                layer.weight.copy_(torch.tensor(w.T, dtype=torch.float32))
                layer.bias.copy_(torch.tensor(b, dtype=torch.float32))

        self.mlp = mlp

    def predict_body(self, features: NDArray[np.float64]) -> NDArray[np.float64]:
        # normalised in float64, then float32 through the network: as training feeds it
        mlp, torch = self.mlp, self._torch
        with torch.no_grad():
            x = torch.from_numpy((features - mlp.input_mean) / mlp.input_std).float()
            y = self.net(x).double().numpy()
        return np.asarray(y * mlp.output_std + mlp.output_mean, dtype=np.float64)


@dataclass
class LoopTiming:
    seconds: float
    """Best of the rounds (wall, one thread)."""
    epochs: int
    flagged: int

    @property
    def epoch_us(self) -> float:
        return 1e6 * self.seconds / self.epochs

    @property
    def samples_per_s(self) -> float:
        """Input samples per second: one speed and one yaw-rate value per 10 ms grid slot."""
        return self.epochs * WINDOW_SAMPLES / self.seconds

    @property
    def x_realtime(self) -> float:
        return self.samples_per_s / GRID_HZ

    def summary(self) -> dict[str, float | int]:
        return {"seconds": self.seconds, "epochs": self.epochs, "epoch_us": self.epoch_us,
                "samples_per_s": self.samples_per_s, "x_realtime": self.x_realtime,
                "flagged_epochs": self.flagged}


def time_loops(inputs: StreamInputs, loops: dict[str, PredictBody], calibration: Calibration,
               rounds: int) -> dict[str, LoopTiming]:
    """Each loop ``rounds`` times, interleaved so drift of the machine hits all alike."""
    best: dict[str, LoopTiming] = {}
    for _ in range(rounds):
        for name, predict_body in loops.items():
            start = time.perf_counter()
            flagged = stream(inputs, predict_body, calibration)
            seconds = time.perf_counter() - start
            if name not in best or seconds < best[name].seconds:
                best[name] = LoopTiming(seconds, inputs.n_epochs, flagged)
    return best


def stage_costs(inputs: StreamInputs, mlp: MlpPredictor, torch_mlp: TorchWindowPredictor,
                calibration: Calibration) -> dict[str, float]:
    """µs per epoch of each stage, timed inside one loop: where the loop's time goes.

    Both predictors run on every window; the monitor gets the numpy prediction.
    """
    clock = time.perf_counter
    monitor = _monitor(calibration)
    totals = np.zeros(4)

    def predict_body(features: NDArray[np.float64]) -> NDArray[np.float64]:
        t0 = clock()
        torch_mlp.predict_body(features)
        t1 = clock()
        body = mlp.predict_body(features)
        totals[1:3] += (t1 - t0, clock() - t1)
        return body

    valid = 0
    t0 = clock()
    for k, motion in _motions(inputs):  # the front end runs as the loop asks for the epoch
        t1 = clock()
        predicted = totals[1] + totals[2]
        run_epoch(monitor, motion, predict_body, inputs.fixes[k])
        t2 = clock()
        if motion is not None:
            valid += 1
            totals[0] += t1 - t0
            totals[3] += (t2 - t1) - (totals[1] + totals[2] - predicted)
        t0 = clock()
    per_epoch = 1e6 * totals / max(1, valid)
    return dict(zip(("front_end_us", "mlp_torch_us", "mlp_numpy_us", "monitor_us"),
                    (float(x) for x in per_epoch), strict=True))


def torch_agreement_m(inputs: StreamInputs, mlp: MlpPredictor,
                      torch_mlp: TorchWindowPredictor, windows: int = 2000) -> float:
    """Largest difference (m) between the two predictors over the drive's first windows."""
    front_end = MotionFrontEnd()
    worst = 0.0
    for k in np.flatnonzero(inputs.valid)[:windows]:
        features = front_end.process(inputs.speed_mps[k], inputs.yaw_rate_rps[k]).features
        diff = np.abs(mlp.predict_body(features) - torch_mlp.predict_body(features)).max()
        worst = max(worst, float(diff))
    return worst


def bench_core(drive: Drive, rounds: int) -> dict[str, Any]:
    """numpy and torch-per-window loops over ``drive``, the ratio and the stage costs."""
    import torch

    torch.set_num_threads(1)  # one core, as the numpy loop
    mlp = load_model(bundled_path("model.npz"))
    calibration = load_calibration(bundled_path("calibration.json"), mlp)
    torch_mlp = TorchWindowPredictor(mlp)
    inputs = stream_inputs(drive)
    agreement = torch_agreement_m(inputs, mlp, torch_mlp)
    if agreement > TORCH_TOLERANCE_M:
        raise RuntimeError(f"torch and numpy predictors differ by {agreement} m: not the same model")
    timing = time_loops(inputs, {"numpy": mlp.predict_body, "torch": torch_mlp.predict_body},
                        calibration, rounds)
    stages = stage_costs(inputs, mlp, torch_mlp, calibration)
    numpy_loop, torch_loop = timing["numpy"], timing["torch"]
    return {
        "drive": drive.name, "input_s": inputs.duration_s, "epochs": inputs.n_epochs,
        "rounds": rounds, "numpy": numpy_loop.summary(), "torch": torch_loop.summary(),
        "ratio": torch_loop.seconds / numpy_loop.seconds,
        "predictor_ratio": stages["mlp_torch_us"] / stages["mlp_numpy_us"],
        "stages_us_per_epoch": stages, "torch_max_difference_m": agreement,
        "torch_version": torch.__version__,
    }


def heap_growth_kib(inputs: StreamInputs, mlp: MlpPredictor, calibration: Calibration) -> float:
    """Live Python/numpy memory (tracemalloc) after the whole drive less after its first tenth:
    what the core keeps per epoch, times the epochs (0 when it keeps nothing)."""
    import tracemalloc

    monitor = _monitor(calibration)
    tenth = inputs.n_epochs // 10
    tracemalloc.start(1)
    first = tracemalloc.get_traced_memory()[0]
    try:
        for k, motion in _motions(inputs):
            if k == tenth:
                first = tracemalloc.get_traced_memory()[0]
            run_epoch(monitor, motion, mlp.predict_body, inputs.fixes[k])
        return (tracemalloc.get_traced_memory()[0] - first) / 1024.0
    finally:
        tracemalloc.stop()


def bench_scaling(drives: list[Drive], rounds: int) -> dict[str, Any]:
    """numpy loop cost per epoch for drives of different lengths: it must stay flat; and
    the memory the core holds over the longest drive."""
    mlp = load_model(bundled_path("model.npz"))
    calibration = load_calibration(bundled_path("calibration.json"), mlp)
    points = []
    inputs = None
    for drive in drives:
        inputs = stream_inputs(drive)
        timing = time_loops(inputs, {"numpy": mlp.predict_body}, calibration, rounds)["numpy"]
        points.append({"minutes": inputs.duration_s / 60.0, **timing.summary()})
    costs = [p["epoch_us"] for p in points]
    return {"points": points, "rounds": rounds,
            "per_epoch_spread": max(costs) / min(costs) if costs else None,
            "heap_growth_kib": heap_growth_kib(inputs, mlp, calibration) if inputs else None}
