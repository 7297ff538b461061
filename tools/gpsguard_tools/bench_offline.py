"""The offline tools' costs: ``gpsguard evaluate`` end to end, and Table 1 training.

``gpsguard evaluate`` runs as its own process, exactly as a user runs it, so its wall time
includes start-up and the report; its peak memory comes from ``wait4`` (the largest process
of its tree: the command or one of its workers). Training runs ``train.train_mlp`` as
``gpsguard train`` does, beside a naive port of the same training — a ``DataLoader`` over a
``TensorDataset`` with shuffling, batch 32, torch's default (unfused) Adam — timed for a few
epochs and extrapolated. ``bench_training`` times the two in turn, ``rounds`` times each.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gpsguard_tools.bench_proc import TreeMemory
from gpsguard_tools.bench_rounds import best_of_alternating
from gpsguard_tools.evaluate import default_jobs
from gpsguard_tools.prepare import prepare_drive
from gpsguard_tools.synth import session_seed, synthesize_drive, synthesize_sessions
from gpsguard_tools.train import (
    BATCH_SIZE,
    LEARNING_RATE,
    TRAIN_FRACTION,
    TrainingResult,
    TrainingSet,
    _network,
    collect_windows,
    train_mlp,
)

TRAIN_SEED = 100
"""``gpsguard defaults`` trains on batch seed 100: sessions 100 000–100 010."""
TRAIN_SESSIONS = 11
SESSION_MINUTES = 20.0

Progress = Callable[[str], None]


PAPER_PROTOCOL = ("turn-by-turn", "stop", "overshoot", "small-bias", "small-bias-scaled")
"""Issue 2's protocol: the paper's four attacks (small-bias in both variants) + clean runs."""


def bench_evaluate(sessions: int, minutes: float, repeats: int, progress: Progress,
                   jobs: int | None = None, attacks: tuple[str, ...] | None = None
                   ) -> dict[str, Any]:
    """``gpsguard evaluate`` on ``sessions`` hdd-like drives (seeds 0…); ``attacks`` (default
    every attack) and the clean runs, every detector row."""
    jobs = jobs or default_jobs()
    with tempfile.TemporaryDirectory(prefix="gpsguard-bench-evaluate-") as tmp:
        session_dir, report_dir = Path(tmp) / "sessions", Path(tmp) / "report"
        progress(f"evaluate: writing {sessions} × {minutes:g} min sessions")
        synthesize_sessions(session_dir, sessions, minutes, "hdd-like", 0)
        argv = ["evaluate", str(session_dir), "--repeats", str(repeats), "--seed", "0",
                "--jobs", str(jobs), "--report-dir", str(report_dir), "--quiet"]
        if attacks:
            argv += ["--attacks", *attacks]
        progress(f"evaluate: gpsguard evaluate, {repeats} repeats, {jobs} jobs, "
                 f"{', '.join(attacks) if attacks else 'every attack'}")
        stderr_path = Path(tmp) / "stderr.txt"
        start = time.perf_counter()
        with open(stderr_path, "wb") as stderr:
            proc = subprocess.Popen([sys.executable, "-m", "gpsguard", *argv],
                                    stdout=subprocess.DEVNULL, stderr=stderr)
            memory = TreeMemory(proc.pid).start()
            _, status, usage = os.wait4(proc.pid, 0)
            memory.stop()
        wall = time.perf_counter() - start
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            raise RuntimeError(f"gpsguard evaluate failed ({proc.returncode}):\n"
                               f"{stderr_path.read_text()[-3000:]}")
        timing = json.loads((report_dir / "report.json").read_text())["timing"]
    return {
        "command": f"gpsguard evaluate SESSIONS --repeats {repeats} --seed 0 --jobs {jobs} "
                   "--report-dir DIR --quiet"
                   + (f" --attacks {' '.join(attacks)}" if attacks else ""),
        "attacks": list(attacks) if attacks else "all",
        "sessions": sessions, "minutes": minutes, "repeats": repeats, "jobs": jobs,
        "wall_seconds": wall, "protocol_seconds": timing["evaluate_seconds"],
        "epochs": timing["epochs"], "epochs_per_second_per_core": timing["epochs_per_second_per_core"],
        "peak_rss_mb": memory.peak_process_mb, "peak_total_pss_mb": memory.peak_total_pss_mb,
        "processes": len(memory.processes_seen),
        "cpu_seconds": usage.ru_utime + usage.ru_stime,
    }


def training_windows(progress: Progress) -> tuple[TrainingSet, float]:
    """The bundled model's 120,000 windows from its 11 × 20-minute sessions; seconds taken."""
    start = time.perf_counter()
    drives = []
    for i in range(TRAIN_SESSIONS):
        progress(f"training data: session {i + 1}/{TRAIN_SESSIONS}")
        drives.append(prepare_drive(synthesize_drive(session_seed(TRAIN_SEED, i), SESSION_MINUTES)))
    return collect_windows(drives), time.perf_counter() - start


def naive_epoch_seconds(data: TrainingSet, epochs: int, seed: int = 0) -> float:
    """Seconds per epoch of the textbook loop: DataLoader, shuffle, batch 32, default Adam."""
    import torch
    from torch.utils.data import DataLoader, TensorDataset

    torch.manual_seed(seed)
    torch.set_num_threads(1)
    order = np.random.default_rng(seed).permutation(data.inputs.shape[0])
    n_train = int(round(TRAIN_FRACTION * order.size))
    train_idx, val_idx = order[:n_train], order[n_train:]
    mean, std = data.inputs[train_idx].mean(axis=0), np.maximum(data.inputs[train_idx].std(axis=0),
                                                                 1e-6)
    out_mean = data.targets[train_idx].mean(axis=0)
    out_std = np.maximum(data.targets[train_idx].std(axis=0), 1e-6)
    x = torch.tensor((data.inputs - mean) / std, dtype=torch.float32)
    y = torch.tensor((data.targets - out_mean) / out_std, dtype=torch.float32)
    scale = torch.tensor(out_std, dtype=torch.float32)
    loader = DataLoader(TensorDataset(x[train_idx], y[train_idx]), batch_size=BATCH_SIZE,
                        shuffle=True, generator=torch.Generator().manual_seed(seed))
    model = _network(torch)
    optimiser = torch.optim.Adam(model.parameters(), lr=LEARNING_RATE)
    start = time.perf_counter()
    for _ in range(epochs):
        model.train()
        for xb, yb in loader:
            optimiser.zero_grad()
            loss = torch.mean(torch.abs(model(xb) - yb) * scale)
            loss.backward()
            optimiser.step()
        with torch.no_grad():
            torch.mean(torch.abs(model(x[val_idx]) - y[val_idx]) * scale)
    return (time.perf_counter() - start) / epochs


def bench_training(epochs: int, naive_epochs: int, progress: Progress,
                   rounds: int = 1) -> dict[str, Any]:
    """Table 1 training (``train_mlp``) and the naive loop, extrapolated to ``epochs``; each
    timed ``rounds`` times in turn, the best of each reported (the data is built once)."""
    data, data_seconds = training_windows(progress)

    def report(epoch: int, train: float, val: float) -> None:
        if epoch % 10 == 0 or epoch == epochs:
            progress(f"training: epoch {epoch}/{epochs}, validation MAE {val:.4f} m")

    def ours() -> tuple[float, TrainingResult | None]:
        progress(f"training: {epochs} epochs on {data.inputs.shape[0]:,} windows")
        trained = train_mlp(data, epochs, seed=0, progress=report)
        return trained.seconds, trained

    def naive_loop() -> tuple[float, TrainingResult | None]:
        progress(f"training: naive DataLoader loop, {naive_epochs} epoch(s)")
        return naive_epoch_seconds(data, naive_epochs), None

    runs = best_of_alternating({"train": ours, "naive": naive_loop}, rounds,
                               lambda run: run[0])
    result, naive = runs.best["train"][1], runs.best["naive"][0]
    assert result is not None
    n_train = int(result.predictor.metadata["train_windows"])
    return {
        "epochs": epochs, "batch_size": BATCH_SIZE, "windows": int(data.inputs.shape[0]),
        "train_windows": n_train, "data_seconds": data_seconds, "rounds": rounds,
        "train_seconds": result.seconds, "samples_per_s": result.samples_per_s,
        "runs_train_seconds": runs.figures["train"],
        "final_val_mae_m": result.val_loss[-1],
        "naive_epochs_timed": naive_epochs, "naive_seconds_per_epoch": naive,
        "runs_naive_seconds_per_epoch": runs.figures["naive"],
        "naive_seconds_extrapolated": naive * epochs,
        "naive_samples_per_s": n_train / naive,
        "speedup": naive * epochs / result.seconds,
    }
