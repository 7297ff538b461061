"""gpsguard calibrate: static thresholds, adaptive state and consistency limits from clean drives."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from gpsguard.artifacts import bundled_path, load_model, save_calibration
from gpsguard.core.predictor import DeadReckoningPredictor, Predictor
from gpsguard_tools.calibrate import (
    TARGET_PER_HOUR,
    calibrate,
    clean_errors,
    consistency,
    gps_noise_m,
    step_offsets,
)
from gpsguard_tools.prepare import PreparedDrive, fix_counts, refuse_sessions
from gpsguard_tools.progress import bar
from gpsguard_tools.receiver_noise import receiver_error, reference_baseline_m
from gpsguard_tools.sessions import load_prepared


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sessions", nargs="+", help="clean HDD sessions (not the training ones)")
    parser.add_argument("--model", type=Path, default=None,
                        help="MLP model (.npz); default: the bundled model")
    parser.add_argument("--out", type=Path, required=True, help="calibration file to write")
    parser.add_argument("--target-per-hour", type=_positive, default=TARGET_PER_HOUR,
                        help="false alarms per hour of driving the thresholds together are "
                             f"set for, an equal share each (default {TARGET_PER_HOUR:g})")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def print_false_alarms(name: str, predictions: dict[str, dict[str, float]],
                       target_per_hour: float) -> None:
    """Per threshold, the static ones then the consistency check's: the rate the
    calibration predicts, the minutes it would need."""
    total = sum(p["predicted_per_hour"] for p in predictions.values())
    print(f"  {name} thresholds: predict {total:.2g} false alarms per hour together "
          f"(target {target_per_hour:g}; {len(predictions)} fitted)")
    for key, p in predictions.items():
        needed = p["minutes_needed"]
        print(f"    {key} {p['threshold']:.3f}: predicts {p['predicted_per_hour']:.2g} per "
              f"hour (at most its share {p['share_per_hour']:.2g} at 95 % confidence, from "
              f"{p['clusters']:.0f} independent exceedances in {p['minutes_driven']:.1f} min); "
              + ("the bound is within 10 % of the fitted tail's threshold"
                 if needed <= p["minutes_driven"] * 1.001 else
                 f"{needed:.3g} min of driving would bring it within 10 % of the fitted "
                 "tail's threshold"))


def quantum_seen(drives: list[PreparedDrive]) -> dict[str, float]:
    """The position grid every calibration drive's figures hold, per axis (the finest over the
    drives: a drive off every grid holds none), as the calibration's ``quantum_north_m`` and
    ``quantum_east_m``; empty when there is none, so an unquantized calibration is as before."""
    north = min((d.quantum.north_m if d.quantum is not None else 0.0) for d in drives)
    east = min((d.quantum.east_m if d.quantum is not None else 0.0) for d in drives)
    return {k: v for k, v in (("quantum_north_m", north), ("quantum_east_m", east)) if v > 0}


def quantum_metadata(drives: list[PreparedDrive], seen: dict[str, float]) -> dict[str, Any]:
    """Each calibration drive's position grid (m; None: none carried) and the one the
    calibration holds."""
    return {"sessions": {d.name: None if d.quantum is None else
                         {"north_m": d.quantum.north_m, "east_m": d.quantum.east_m}
                         for d in drives},
            "north_m": seen.get("quantum_north_m", 0.0),
            "east_m": seen.get("quantum_east_m", 0.0)}


def run(args: argparse.Namespace) -> int:
    drives = load_prepared(args.sessions, args.quiet)
    baseline = reference_baseline_m(drives)
    # a metre-level receiver (one that needs the summed learning) also sets the filter's gains
    receiver = receiver_error(drives) if baseline > 0 else (0.0, 0.0)
    model_path = args.model or bundled_path("model.npz")
    predictors: list[Predictor] = [load_model(model_path), DeadReckoningPredictor()]
    sections = {}
    predictions = {}
    errors_by_name = {}
    with bar(len(drives) * len(predictors), "calibrating", "drive", args.quiet) as progress:
        for predictor in predictors:
            errors = []
            for drive in drives:
                errors.append(clean_errors(drive, predictor, baseline, receiver=receiver))
                progress.update(1)
            errors_by_name[predictor.name] = errors
            if predictor is predictors[0]:
                counts = [fix_counts(d, e.t_s.size) for d, e in zip(drives, errors, strict=True)]
                progress.clear()
                for c in counts:
                    print(c.summary("compared"))
                refuse_sessions(counts, "compared")
            sections[predictor.name] = calibrate(errors, predictor, baseline > 0,
                                                 args.target_per_hour)
            predictions[predictor.name] = sections[predictor.name].pop("false_alarms")
            if baseline > 0:
                sections[predictor.name]["reference_baseline_m"] = baseline
                sections[predictor.name]["reference_noise_m"] = receiver[0]
                sections[predictor.name]["reference_wander_m2_s"] = receiver[1]
    seen = quantum_seen(drives)
    for predictor in predictors:
        sections[predictor.name].update(seen)
    noise = gps_noise_m(errors_by_name["dead-reckoning"])
    for predictor in predictors:
        errors = errors_by_name[predictor.name]
        if "step_revert_s" in sections[predictor.name]:
            # the horizons see what the daemon's monitor sees: fixes less the steps held
            errors = [clean_errors(drive, predictor, baseline,
                                   step_offsets(e, sections[predictor.name]), receiver)
                      for drive, e in zip(drives, errors, strict=True)]
        sections[predictor.name]["consistency"] = consistency(
            errors, noise, baseline > 0, sections[predictor.name].get("step_revert_s", 0.0),
            args.target_per_hour)
        predictions[predictor.name].update(
            sections[predictor.name]["consistency"].pop("false_alarms"))
    document = {
        "sessions": [d.name for d in drives],
        "model": str(model_path.name),
        "gps_noise_m": noise,
        "predictors": sections,
        "metadata": {"false_alarms": predictions, "target_per_hour": args.target_per_hour,
                     "position_quantum": quantum_metadata(drives, seen)},
    }
    save_calibration(document, args.out)
    for name, section in sections.items():
        print(f"{name}: {section['epochs_used']} epochs from {len(drives)} sessions; "
              f"displacement threshold {section['displacement_threshold_m']:.3f} m "
              f"(largest clean error {section['max_displacement_error_m']:.3f} m), speed threshold "
              f"{section['speed_threshold_mps']:.2f} m/s; mu0 {section['mu0_m']:.4f} m, "
              f"sigma0 {section['sigma0_m']:.4f} m, n0 {section['n0']}"
              + (f"; {section['steps_found']} position steps jumped back within "
                 f"{section['step_revert_s']:.1f} s" if "step_revert_s" in section else ""))
        print_false_alarms(name, predictions[name], args.target_per_hour)
        c = section["consistency"]
        print(f"  consistency: gps noise {c['gps_noise_m']:.3f} m, {100 * c['distance_sigma']:.2f}"
              f" % of distance, residual yaw bias {math.degrees(c['bias_sigma_rps']):.4f} deg/s, "
              f"latched track {100 * c['track_distance_sigma']:.2f} % of distance; "
              + ", ".join(f"{h['horizon_s']:g} s: z > {h['z_threshold']:.2f} or CUSUM > "
                          f"{h['cusum_threshold']:.1f}"
                          + (f" or along-track z > {h['odometer_threshold']:.2f}"
                             if "odometer_threshold" in h else "") for h in c["horizons"])
              + (f"; along-track against the odometer: {o['noise_m']:.2f} m + "
                 f"{100 * o['distance_sigma']:.3f} % of distance"
                 if (o := c.get("odometer")) is not None else ""))
    if seen:
        print(f"calibration drives' positions in steps of {seen.get('quantum_north_m', 0.0):.1f} m "
              f"north, {seen.get('quantum_east_m', 0.0):.1f} m east: in these figures already "
              "(a receiver's grid adds only what lies beyond it)")
    print(f"wrote {args.out}")
    return 0
