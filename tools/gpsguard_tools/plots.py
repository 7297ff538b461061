"""Plots for the offline tools (matplotlib, imported only here, Agg backend)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_losses(train: Sequence[float], val: Sequence[float], path: Path) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    epochs = np.arange(1, len(train) + 1)
    ax.plot(epochs, train, label="training (70 %)")
    ax.plot(epochs, val, label="validation (30 %)")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MAE of displacement (m)")
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def roc_points(labels: NDArray[np.bool_], scores: NDArray[np.float64],
               n: int = 400) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(false-positive rate, true-positive rate) at ``n`` score thresholds."""
    pos, neg = max(1, int(labels.sum())), max(1, int((~labels).sum()))
    order = np.argsort(-scores, kind="mergesort")
    tps = np.cumsum(labels[order]) / pos
    fps = np.cumsum(~labels[order]) / neg
    pick = np.linspace(0, scores.size - 1, min(n, scores.size)).astype(int)
    return np.concatenate(([0.0], fps[pick])), np.concatenate(([0.0], tps[pick]))


def plot_roc(curves: Mapping[str, Mapping[str, tuple[NDArray[np.float64], NDArray[np.float64]]]],
             path: Path, title: str) -> None:
    """One panel per attack, one curve per detector row."""
    plt = _pyplot()
    attacks = list(next(iter(curves.values())).keys()) if curves else []
    fig, axes = plt.subplots(1, max(1, len(attacks)), figsize=(4 * max(1, len(attacks)), 4),
                             squeeze=False)
    for ax, attack in zip(axes[0], attacks, strict=False):
        for row, per_attack in curves.items():
            if attack in per_attack:
                fpr, tpr = per_attack[attack]
                ax.plot(fpr, tpr, label=row)
        ax.set_xscale("symlog", linthresh=1e-3)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.01)
        ax.set_title(attack)
        ax.set_xlabel("false-positive rate")
        ax.grid(True, alpha=0.3)
    axes[0][0].set_ylabel("true-positive rate")
    axes[0][0].legend(loc="lower right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
