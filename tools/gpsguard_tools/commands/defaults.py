"""gpsguard defaults: regenerate the bundled model and calibrations from documented seeds.

    synth hdd-like  11 × 20 min, seed 100  → train (200 epochs, seed 0) → model.npz
    synth hdd-like   5 × 20 min, seed 200  → calibrate with model.npz   → calibration.json
    synth consumer  11 × 20 min, seed 400  → train (200 epochs, seed 0) → model-consumer.npz
    synth consumer   5 × 20 min, seed 300  → calibrate with model-consumer.npz
                                                                        → calibration-consumer.json
    synth phone     11 × 20 min, seed 600  → train (200 epochs, seed 0) → model-phone.npz
    synth phone      5 × 20 min, seed 700  → calibrate with model-phone.npz
                                                                        → calibration-phone.json

Training is deterministic (seeded, single-threaded torch on the CPU), so on the same torch
build the model comes out bit-for-bit; the evaluation sessions (seeds 0–4) are never used.
The bundled hdd-like and consumer calibrations predate the consistency thresholds' tail bound
(docs/calibrating.md): this command now writes calibrations from the bound, which differ from
those two files, and their Table 2 (docs/table2-*.md) was measured with the bundled files.
The phone calibration is this command's (docs/table2-phone.md).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

from gpsguard.artifacts import BUNDLED_PROFILES, bundled_path
from gpsguard.commands.argtypes import positive_int
from gpsguard_tools.commands import calibrate as calibrate_cmd
from gpsguard_tools.commands import synth as synth_cmd
from gpsguard_tools.commands import train as train_cmd

PROFILES = (
    # profile, (training sessions, seed), (calibration sessions, seed)
    ("hdd-like", (11, 100), (5, 200)),
    ("consumer", (11, 400), (5, 300)),
    ("phone", (11, 600), (5, 700)),
)
MINUTES = 20.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out-dir", type=Path, default=None,
                        help="where to write (default: the package's data folder)")
    parser.add_argument("--work-dir", type=Path, default=None,
                        help="where to keep the synthetic sessions (default: a temp folder)")
    parser.add_argument("--epochs", type=positive_int, default=200, help="training epochs (default 200)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    out_dir = args.out_dir or bundled_path("model.npz").parent
    out_dir.mkdir(parents=True, exist_ok=True)
    quiet = ["--quiet"] if args.quiet else []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work_dir or Path(tmp)
        for profile, (n_train, train_seed), (n_cal, cal_seed) in PROFILES:
            model_name, calibration_name = BUNDLED_PROFILES[profile]
            model = out_dir / model_name
            train_dir = _synth(work, profile, n_train, train_seed, quiet)
            train_cmd.run(command_args(train_cmd, [
                str(train_dir), "--out", str(model), "--epochs", str(args.epochs), "--seed", "0",
                "--loss-plot", str(model.with_suffix(".loss.png")), *quiet]))
            cal_dir = _synth(work, profile, n_cal, cal_seed, quiet)
            calibrate_cmd.run(command_args(calibrate_cmd, [
                str(cal_dir), "--model", str(model), "--out", str(out_dir / calibration_name),
                *quiet]))
    return 0


def command_args(command: Any, argv: list[str]) -> argparse.Namespace:
    """``argv`` parsed by ``command``'s own parser: every option it has, at its default
    unless given, as ``gpsguard <command> argv`` would see them."""
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    return parser.parse_args(argv)


def _synth(work: Path, profile: str, sessions: int, seed: int, quiet: list[str]) -> Path:
    out = work / f"{profile}-seed{seed}"
    synth_cmd.run(command_args(synth_cmd, [
        "--out", str(out), "--sessions", str(sessions), "--minutes", str(MINUTES),
        "--profile", profile, "--seed", str(seed), *quiet]))
    return out
