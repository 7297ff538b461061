"""Plots for the offline tools (matplotlib, imported only here, Agg backend)."""

from __future__ import annotations

import math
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


ROC_COLUMNS = 3
ROC_STYLES = ("-", "--", "-.", ":")


Curves = Mapping[str, Mapping[str, tuple[NDArray[np.float64], NDArray[np.float64]]]]
"""Detector row → attack → (false-positive rates, true-positive rates)."""


def plot_roc(curves: Curves, path: Path, title: str) -> None:
    """Write ``roc_figure`` as a PNG."""
    plt = _pyplot()
    fig = roc_figure(curves, title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def roc_figure(curves: Curves, title: str) -> Any:
    """A grid of panels, one per attack (titled), one curve per detector row (one legend
    for all); the false-positive rate on a symlog axis, so the rates that matter (under
    1e-2) are not squeezed into the left edge. Curves that coincide stay visible: each
    row has its own colour and dash."""
    plt = _pyplot()
    attacks = sorted({a for per_attack in curves.values() for a in per_attack})
    columns = max(1, min(ROC_COLUMNS, len(attacks)))
    rows = max(1, math.ceil(len(attacks) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.6 * rows + 0.9),
                             squeeze=False, sharex=True, sharey=True, layout="constrained")
    styles = {row: (f"C{i % 10}", ROC_STYLES[i % len(ROC_STYLES)])
              for i, row in enumerate(curves)}
    for ax, attack in zip(axes.flat, attacks, strict=False):
        fpr_chance = np.concatenate(([0.0], np.logspace(-4, 0, 50)))
        ax.plot(fpr_chance, fpr_chance, color="0.7", lw=0.8, ls=":", label="chance")
        for row, per_attack in curves.items():
            if attack in per_attack:
                fpr, tpr = per_attack[attack]
                colour, dash = styles[row]
                ax.plot(fpr, tpr, color=colour, ls=dash, lw=1.6, label=row)
        ax.set_xscale("symlog", linthresh=1e-3)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.01)
        ax.set_title(attack, fontsize="large")
        ax.grid(True, alpha=0.3)
    for ax in axes.flat[len(attacks):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("true-positive rate")
    for column in range(columns):  # the lowest panel of each column is labelled
        lowest = axes[(len(attacks) - 1 - column) // columns, column] if column < len(attacks) else None
        if lowest is not None:
            lowest.set_xlabel("false-positive rate (symlog)")
            lowest.xaxis.set_tick_params(labelbottom=True)
    legend: dict[str, Any] = {}
    for ax in axes.flat[:len(attacks)]:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(label, handle)
    fig.legend(list(legend.values()), list(legend), loc="outside lower center",
               ncols=min(len(legend), 7), fontsize="medium", title="detector row")
    fig.suptitle(title, fontsize="x-large")
    return fig
