"""Training of the paper's MLP (Table 1) with torch, exported to a plain .npz.

Windows and targets come from clean drives: each 0.1 s epoch with a GPS fix at both ends
gives one window of 10 samples (the predictor inputs) and, as target, the GPS displacement
over it, rotated into the body frame at the window's start with the heading that the
runtime reference (``core.reference``) tracks on that drive — so the network learns
exactly the job it does at run time, heading-reference error included. A receiver slower
than 10 Hz (a 1 Hz phone) has fixes several windows apart: each window of the span gets its
dead-reckoning displacement plus an equal share of what the span's dead reckoning misses of
the GPS displacement, so the network learns the speedometer's and gyro's errors all the same.

Speed: all windows are tensors built once; each epoch draws one permutation, gathers once
and slices contiguous batches (no DataLoader); fused Adam; single-threaded (faster than a
thread pool for a net this small).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.core.build import build_monitor, observing_thresholds
from gpsguard.core.epoch import replayed, run_epoch
from gpsguard.core.predictor import LAYER_SIZES, DeadReckoningPredictor, MlpPredictor
from gpsguard_tools.prepare import FixCounts, PreparedDrive, epoch_fixes, fix_counts, predict_bodies

DEFAULT_SAMPLES = 120_000
DEFAULT_EPOCHS = 200
BATCH_SIZE = 32
TRAIN_FRACTION = 0.7
LEARNING_RATE = 1e-3
FINAL_LEARNING_RATE = 1e-5
MAX_SPAN_WINDOWS = 12
"""Fixes at most this many 0.1 s windows apart give targets (a 1.2 s receiver's period);
a longer gap (a tunnel) gives none."""


@dataclass
class TrainingSet:
    inputs: NDArray[np.float64]
    targets: NDArray[np.float64]
    sessions: list[str]
    fixes: list[FixCounts] = field(default_factory=list)
    """Per session used: its fixes, judged = the fixes that gave a window."""


@dataclass
class TrainingResult:
    predictor: MlpPredictor
    train_loss: list[float]
    val_loss: list[float]
    seconds: float
    samples_per_s: float
    extra: dict[str, Any] = field(default_factory=dict)


def collect_windows(drives: Sequence[PreparedDrive], limit: int = DEFAULT_SAMPLES) -> TrainingSet:
    """Windows and body-frame GPS targets from clean drives, in drive order, up to ``limit``."""
    inputs, targets, names = [], [], []
    counts: list[FixCounts] = []
    total = 0
    dr = DeadReckoningPredictor()
    for drive in drives:
        x, y, fixes_used = _drive_windows(drive, dr)
        inputs.append(x)
        targets.append(y)
        names.append(drive.name)
        counts.append(fix_counts(drive, fixes_used))
        total += x.shape[0]
        if total >= limit:
            break
    all_x = np.concatenate(inputs)[:limit]
    all_y = np.concatenate(targets)[:limit]
    return TrainingSet(all_x, all_y, names, counts)


def _drive_windows(drive: PreparedDrive, dr: DeadReckoningPredictor
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """Windows, their targets, and how many fixes gave them."""
    fixes = epoch_fixes(drive, drive.gps_east_m, drive.gps_north_m)
    bodies = predict_bodies(drive, dr)
    monitor = build_monitor(observing_thresholds(), "observing")
    predict_body = replayed(bodies)
    xs: list[NDArray[np.float64]] = []
    ys: list[tuple[float, float]] = []
    previous = None
    fixes_used = 0
    span: list[tuple[NDArray[np.float64], float, NDArray[np.float64]]] | None = []
    """The windows since ``previous``: (features, heading at its start, dead reckoning);
    None when one of them cannot give a target (no motion, no heading, several windows)."""
    for motion, fix, body in zip(drive.motions, fixes, bodies, strict=True):
        heading = monitor.reference.heading_rad
        known = monitor.reference.heading_known
        run_epoch(monitor, motion, predict_body, fix)
        if motion is None or body is None:
            previous, span = None, []
            continue
        if span is not None:
            span = span + [(motion.features[0], heading, body[0])] \
                if known and motion.n_windows == 1 else None
        if fix is None:
            continue
        if previous is not None and span is not None and len(span) <= MAX_SPAN_WINDOWS:
            de, dn = fix.east_m - previous.east_m, fix.north_m - previous.north_m
            fixes_used += 1
            for features, target in _span_targets(span, de, dn):
                xs.append(features)
                ys.append(target)
        previous, span = fix, []
    return (np.asarray(xs).reshape(-1, LAYER_SIZES[0]), np.asarray(ys).reshape(-1, 2),
            fixes_used)


def _span_targets(span: list[tuple[NDArray[np.float64], float, NDArray[np.float64]]],
                  de: float, dn: float) -> list[tuple[NDArray[np.float64], tuple[float, float]]]:
    """Each window's body-frame target from the GPS displacement (``de``, ``dn``, m) over the
    span: its dead reckoning plus an equal share of what the span's dead reckoning misses
    (in the world frame), so the targets add up to the GPS displacement. One window: the
    GPS displacement rotated into its body frame, whatever its dead reckoning."""
    if len(span) == 1:
        _, heading, _ = span[0]
        c, s = math.cos(heading), math.sin(heading)
        return [(span[0][0], (c * de + s * dn, -s * de + c * dn))]
    miss_e, miss_n = de, dn
    for _, heading, (bx, by) in span:
        c, s = math.cos(heading), math.sin(heading)
        miss_e -= c * bx - s * by
        miss_n -= s * bx + c * by
    share_e, share_n = miss_e / len(span), miss_n / len(span)
    out = []
    for features, heading, (bx, by) in span:
        c, s = math.cos(heading), math.sin(heading)
        out.append((features, (float(bx) + c * share_e + s * share_n,
                               float(by) - s * share_e + c * share_n)))
    return out


def train_mlp(data: TrainingSet, epochs: int = DEFAULT_EPOCHS, seed: int = 0,
              progress: Callable[[int, float, float], None] | None = None) -> TrainingResult:
    """Table 1: MAE loss, Adam, batch 32, ``epochs`` epochs, 70:30 split. Deterministic."""
    import torch

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    rng = np.random.default_rng(seed)
    order = rng.permutation(data.inputs.shape[0])
    n_train = int(round(TRAIN_FRACTION * order.size))
    train_idx, val_idx = order[:n_train], order[n_train:]
    in_mean = data.inputs[train_idx].mean(axis=0)
    in_std = np.maximum(data.inputs[train_idx].std(axis=0), 1e-6)
    out_mean = data.targets[train_idx].mean(axis=0)
    out_std = np.maximum(data.targets[train_idx].std(axis=0), 1e-6)
    x = torch.tensor((data.inputs - in_mean) / in_std, dtype=torch.float32)
    y = torch.tensor((data.targets - out_mean) / out_std, dtype=torch.float32)
    model = _network(torch)
    optimiser = torch.optim.Adam(model.parameters(), lr=LEARNING_RATE, fused=True)
    gamma = (FINAL_LEARNING_RATE / LEARNING_RATE) ** (1.0 / max(1, epochs - 1))
    schedule = torch.optim.lr_scheduler.ExponentialLR(optimiser, gamma)
    scale = torch.tensor(out_std, dtype=torch.float32)
    x_train, y_train = x[train_idx], y[train_idx]
    x_val, y_val = x[val_idx], y[val_idx]
    generator = torch.Generator().manual_seed(seed)
    train_loss, val_loss = [], []
    start = time.perf_counter()
    for epoch in range(epochs):
        # one gather per epoch, then contiguous slices: cheaper than indexing every batch
        perm = torch.randperm(n_train, generator=generator)
        xs, ys = x_train[perm], y_train[perm]
        model.train()
        total = torch.zeros(())
        for b in range(0, n_train, BATCH_SIZE):
            optimiser.zero_grad(set_to_none=True)
            loss = torch.mean(torch.abs(model(xs[b:b + BATCH_SIZE]) - ys[b:b + BATCH_SIZE])
                              * scale)
            loss.backward()
            optimiser.step()
            total += loss.detach() * min(BATCH_SIZE, n_train - b)
        schedule.step()
        with torch.no_grad():
            val = float(torch.mean(torch.abs(model(x_val) - y_val) * scale))
        train_loss.append(float(total) / n_train)
        val_loss.append(val)
        if progress is not None:
            progress(epoch + 1, train_loss[-1], val)
    seconds = time.perf_counter() - start
    predictor = _export(model, in_mean, in_std, out_mean, out_std)
    predictor.metadata = {
        "epochs": epochs, "batch_size": BATCH_SIZE, "seed": seed, "loss": "mae",
        "optimiser": f"adam lr {LEARNING_RATE} exp-decay to {FINAL_LEARNING_RATE}",
        "train_windows": int(n_train), "val_windows": int(val_idx.size),
        "sessions": data.sessions, "final_train_mae_m": train_loss[-1],
        "final_val_mae_m": val_loss[-1], "torch": torch.__version__,
    }
    return TrainingResult(predictor, train_loss, val_loss, seconds,
                          epochs * n_train / seconds)


def _network(torch: Any) -> Any:
    layers: list[Any] = []
    for i in range(len(LAYER_SIZES) - 1):
        layers.append(torch.nn.Linear(LAYER_SIZES[i], LAYER_SIZES[i + 1]))
        if i < len(LAYER_SIZES) - 2:
            layers.append(torch.nn.Tanh())
    return torch.nn.Sequential(*layers)


def _export(model: Any, in_mean: NDArray[np.float64], in_std: NDArray[np.float64],
            out_mean: NDArray[np.float64], out_std: NDArray[np.float64]) -> MlpPredictor:
    linears = [m for m in model if hasattr(m, "weight")]
    weights = [m.weight.detach().double().numpy().T.copy() for m in linears]
    biases = [m.bias.detach().double().numpy().copy() for m in linears]
    return MlpPredictor(weights, biases, in_mean, in_std, out_mean, out_std)


def torch_forward(predictor: MlpPredictor, features: NDArray[np.float64]) -> NDArray[np.float64]:
    """The same network run through torch (float64), for the numpy/torch parity check."""
    import torch

    h = torch.tensor((features - predictor.input_mean) / predictor.input_std)
    last = len(predictor.weights) - 1
    for i, (w, b) in enumerate(zip(predictor.weights, predictor.biases, strict=True)):
        h = torch.nn.functional.linear(h, torch.tensor(w.T), torch.tensor(b))
        if i < last:
            h = torch.tanh(h)
    return h.numpy() * predictor.output_std + predictor.output_mean
