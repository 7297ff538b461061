"""gpsguard train: train the displacement MLP on clean sessions (Table 1), export .npz."""

from __future__ import annotations

import argparse
from pathlib import Path

from gpsguard.artifacts import save_model
from gpsguard.commands.argtypes import non_negative_int, positive_int
from gpsguard_tools.prepare import refuse_sessions
from gpsguard_tools.progress import bar
from gpsguard_tools.sessions import load_prepared
from gpsguard_tools.train import DEFAULT_EPOCHS, DEFAULT_SAMPLES, collect_windows, train_mlp


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sessions", nargs="+", help="clean HDD sessions (or folders of them)")
    parser.add_argument("--out", type=Path, required=True, help="model file to write (.npz)")
    parser.add_argument("--epochs", type=positive_int, default=DEFAULT_EPOCHS,
                        help=f"training epochs (default {DEFAULT_EPOCHS})")
    parser.add_argument("--samples", type=positive_int, default=DEFAULT_SAMPLES,
                        help=f"clean windows to use (default {DEFAULT_SAMPLES})")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed (default 0)")
    parser.add_argument("--loss-plot", type=Path, default=None,
                        help="PNG of the loss curves (default: next to --out)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    drives = load_prepared(args.sessions, args.quiet)
    data = collect_windows(drives, args.samples)
    for c in data.fixes:
        print(c.summary("gave a training window"))
    refuse_sessions(data.fixes, "gave a training window")
    print(f"training on {data.inputs.shape[0]} windows from {len(data.sessions)} sessions")
    with bar(args.epochs, "training", "epoch", args.quiet) as progress:
        def report(epoch: int, train: float, val: float) -> None:
            progress.set_postfix(train_mae_m=f"{train:.4f}", val_mae_m=f"{val:.4f}")
            progress.update(1)
        result = train_mlp(data, args.epochs, args.seed, report)
    identity = save_model(result.predictor, args.out)
    plot_path = args.loss_plot or args.out.with_suffix(".loss.png")
    from gpsguard_tools.plots import plot_losses

    plot_losses(result.train_loss, result.val_loss, plot_path)
    print(f"wrote {args.out} ({identity}); loss curves {plot_path}")
    print(f"final MAE train {result.train_loss[-1]:.4f} m, validation {result.val_loss[-1]:.4f} m;"
          f" {result.seconds:.1f} s, {result.samples_per_s:,.0f} samples/s")
    return 0
