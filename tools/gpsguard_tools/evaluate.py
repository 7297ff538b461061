"""The paper's evaluation protocol, with baselines beside the method.

For each attack type, every session × repeat gets one attack instance at a random onset
(seeded from ``(seed, session, attack, repeat)``); every detector row runs over the whole
spoofed session. Per run: per-epoch accuracy, sensitivity, specificity and AUC over all
epochs with a GPS fix, and the detection delay (onset → first flagged attacked epoch).
On the offset label (the position is spoofed) the monitor's alarm — latched or not — gives
``offset_sensitivity``/``offset_specificity`` and the alarm delay (onset → first alarm),
which is the detection delay reported for the drift attacks.
Clean runs list every alarm (``clean_alarms``): false alarms per hour (alarm onsets per hour
of driving), the time under alarm and the longest alarm.
Sessions are spread over ``jobs`` worker processes; each worker caches its prepared drives.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard.artifacts import (
    BUNDLED_PROFILES,
    DEFAULT_PROFILE,
    bundled_artifacts,
    load_calibration,
    load_calibration_document,
    load_consistency,
    load_model,
)
from gpsguard.core.build import build_monitor, paper_calibration
from gpsguard.core.predictor import DeadReckoningPredictor, Predictor
from gpsguard.core.quantum import PositionQuantum
from gpsguard_tools import attacks, hdd
from gpsguard_tools.clean_alarms import CleanAlarm, list_alarms
from gpsguard_tools.metrics import run_metrics
from gpsguard_tools.prepare import (
    EpochMonitor,
    FixCounts,
    PreparedDrive,
    epoch_fixes,
    fix_counts,
    predict_bodies,
    prepare_drive,
    run_monitor,
)

ROWS = ("gpsguard", "gpsguard-epoch", "paper", "static-only", "dead-reckoning", "chi2-gate")
CLEAN = "clean"
SCALED_RATIO = 1.41 / 1.79
"""The paper's step-to-threshold ratio, used for small-bias-scaled."""


@dataclass(frozen=True)
class EvalSetup:
    model_path: Path
    calibration_path: Path
    attack_kinds: tuple[str, ...]
    repeats: int
    seed: int
    drift_mps: float | None = None
    """slow-drift's rate when fixed (``--drift-mps``); None = drawn per run."""


@dataclass
class RunRecord:
    row: str
    attack: str
    session: str
    repeat: int
    applicable: bool
    metrics: dict[str, float] = field(default_factory=dict)


@dataclass
class TaskResult:
    records: list[RunRecord]
    roc: dict[tuple[str, str], tuple[NDArray[np.bool_], NDArray[np.float64]]]
    clean_alarms: dict[str, list[CleanAlarm]]
    clean_hours: float
    epochs: int
    fixes: list[FixCounts] = field(default_factory=list)
    """The clean run's: the session's fixes, and how many the gpsguard row judged."""


class Rows:
    """Builds a fresh monitor for every detector row, from one model and calibration."""

    def __init__(self, setup: EvalSetup) -> None:
        self.mlp = load_model(setup.model_path)
        self.dr = DeadReckoningPredictor()
        self.cal_mlp = load_calibration(setup.calibration_path, self.mlp)
        self.cal_dr = load_calibration(setup.calibration_path, self.dr)
        self.consistency_mlp = load_consistency(setup.calibration_path, self.mlp)
        # the method as published has no standstill check, no summed learning, no step hold
        self.cal_paper = paper_calibration(self.cal_mlp)
        self.gps_noise_m = float(load_calibration_document(setup.calibration_path)
                                 .get("gps_noise_m", 0.05))

    def predictors(self) -> dict[str, Predictor]:
        return {"mlp": self.mlp, "dead-reckoning": self.dr}

    def scaled_step_m(self) -> float | None:
        threshold = self.cal_mlp.displacement_threshold_m
        return SCALED_RATIO * threshold if threshold < 1.41 else None

    def epsilon_m(self) -> float:
        """The calibration's ε0 = k·σ0, what stealthy-drift stays under."""
        return self.cal_mlp.epsilon_sigmas * self.cal_mlp.sigma0_m

    def build(self, quantum: PositionQuantum | None = None
              ) -> dict[str, tuple[str, Callable[[], EpochMonitor]]]:
        """Row name → (predictor key, monitor factory), for a session whose positions sit on
        the grid ``quantum`` (``PreparedDrive.quantum``)."""
        from gpsguard_tools.baselines import chi2_gate_monitor

        q = quantum
        return {
            "gpsguard": ("mlp", lambda: build_monitor(self.cal_mlp, "gpsguard",
                                                      self.consistency_mlp, q)),
            "gpsguard-epoch": ("mlp", lambda: build_monitor(self.cal_mlp, "gpsguard-epoch",
                                                            quantum=q)),
            "paper": ("mlp", lambda: build_monitor(self.cal_paper, "paper")),
            "static-only": ("mlp", lambda: build_monitor(self.cal_mlp, "static-only",
                                                         quantum=q)),
            "dead-reckoning": ("dead-reckoning",
                               lambda: build_monitor(self.cal_dr, "gpsguard-epoch", quantum=q)),
            "chi2-gate": ("dead-reckoning", lambda: chi2_gate_monitor(self.gps_noise_m)),
        }


def attack_track(drive: PreparedDrive) -> attacks.Track:
    """Speed per epoch and the clean GPS course (over the last second, held when slow)."""
    fixes = epoch_fixes(drive, drive.gps_east_m, drive.gps_north_m)
    en = np.array([(f.east_m, f.north_m) if f else (np.nan, np.nan) for f in fixes])
    lag = 10
    d = en[lag:] - en[:-lag]
    course = np.full(len(fixes), np.nan)
    moving = np.hypot(d[:, 0], d[:, 1]) > 2.0
    course[lag:] = np.where(moving, np.arctan2(d[:, 1], d[:, 0]), np.nan)
    course = _hold(course)
    return attacks.Track(drive.epoch_t_s, drive.sensor_speed_mps, course, drive.attack_epoch_s)


def _hold(x: NDArray[np.float64]) -> NDArray[np.float64]:
    idx = np.where(np.isfinite(x), np.arange(x.size), 0)
    np.maximum.accumulate(idx, out=idx)
    out = x[idx]
    return np.where(np.isfinite(out), out, 0.0)


CACHE_SESSIONS = 8
_CACHE: dict[str, tuple[PreparedDrive, dict[str, list[NDArray[np.float64] | None]]]] = {}
_ROWS: dict[EvalSetup, Rows] = {}


def _session(path: str, rows: Rows) -> tuple[PreparedDrive,
                                               dict[str, list[NDArray[np.float64] | None]]]:
    if path not in _CACHE:
        drive, _ = hdd.read_drive(path)
        prepared = prepare_drive(drive)
        bodies = {k: predict_bodies(prepared, p) for k, p in rows.predictors().items()}
        if len(_CACHE) >= CACHE_SESSIONS:  # bounded: drop the oldest
            del _CACHE[next(iter(_CACHE))]
        _CACHE[path] = (prepared, bodies)
    return _CACHE[path]


def run_task(setup: EvalSetup, session_index: int, path: str, attack: str) -> TaskResult:
    """All repeats of one attack (or the clean run) on one session, every row."""
    rows = _ROWS.setdefault(setup, Rows(setup))
    prepared, bodies = _session(path, rows)
    factories = rows.build(prepared.quantum)
    clean = epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m)
    has_fix = np.array([f is not None for f in clean])
    clean_en = _en(clean)
    result = TaskResult([], {}, {}, 0.0, 0)
    if attack == CLEAN:
        for row, (key, factory) in factories.items():
            result.clean_alarms[row], judged = list_alarms(factory(), prepared, bodies[key], clean)
            result.epochs += len(clean)
            if row == ROWS[0]:
                result.fixes.append(fix_counts(prepared, judged))
        result.clean_hours = float(prepared.epoch_t_s[-1] - prepared.t0_s) / 3600.0
        return result
    track = attack_track(prepared)
    still = attacks.still_at(track, prepared.gps_t_s)
    kind_index = attacks.ATTACK_KINDS.index(attack)
    scaled = rows.scaled_step_m()
    for repeat in range(setup.repeats):
        rng = np.random.default_rng([setup.seed, session_index, kind_index, repeat])
        if attack == "small-bias-scaled" and scaled is None:
            # only run when the static threshold is below the paper's 1.41 m step
            spec = None
        else:
            spec = attacks.draw_attack(attack, track, rng, scaled, rows.epsilon_m(),
                                       setup.drift_mps)
        if spec is None:
            result.records += [RunRecord(r, attack, prepared.name, repeat, False)
                               for r in factories]
            continue
        oe, on = attacks.offsets(spec, prepared.gps_t_s, prepared.gps_east_m,
                                 prepared.gps_north_m, still)
        spoofed = epoch_fixes(prepared, prepared.gps_east_m + oe, prepared.gps_north_m + on)
        labels = attacks.epoch_labels(clean_en, _en(spoofed), has_fix)
        for row, (key, factory) in factories.items():
            run = run_monitor(factory(), prepared, bodies[key], spoofed)
            m = run_metrics(run.decided | has_fix, labels.attacked, run.flagged, run.score,
                            prepared.epoch_t_s, spec.onset_s, labels.offset, run.alarmed)
            result.records.append(RunRecord(row, attack, prepared.name, repeat, True,
                                            dict(m.__dict__)))
            scored = has_fix
            y, s = result.roc.get((row, attack), (np.zeros(0, bool), np.zeros(0)))
            result.roc[(row, attack)] = (np.concatenate([y, labels.attacked[scored]]),
                                         np.concatenate([s, run.score[scored]]))
            result.epochs += len(spoofed)
    return result


def _en(fixes: Sequence[Any]) -> NDArray[np.float64]:
    return np.array([(f.east_m, f.north_m) if f is not None else (0.0, 0.0) for f in fixes])


def evaluate(session_paths: Sequence[Path], setup: EvalSetup, jobs: int,
             progress: Callable[[], None] | None = None) -> tuple[list[TaskResult], float]:
    """Run every (session, attack) task; returns the results and the wall time (s)."""
    tasks = [(i, str(p), a) for i, p in enumerate(session_paths)
             for a in (*setup.attack_kinds, CLEAN)]
    start = time.perf_counter()
    results = []
    if jobs <= 1:
        for i, p, a in tasks:
            results.append(run_task(setup, i, p, a))
            if progress:
                progress()
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(run_task, setup, i, p, a) for i, p, a in tasks]
            for fut in futures:
                results.append(fut.result())
                if progress:
                    progress()
    return results, time.perf_counter() - start


def bundled_profile(profile: str) -> str:
    """The bundled profile whose model and calibration fit sessions of ``profile`` (from
    their metadata; ``a,b`` for a mix): itself when bundled, else the default (hdd-like,
    e.g. real HDD drives, which have no profile). A mix of bundled profiles is an error:
    no one model and calibration fits both."""
    names = set(profile.split(","))
    known = names & set(BUNDLED_PROFILES)
    if len(known) > 1:
        raise SystemExit(f"gpsguard evaluate: sessions of several profiles ({profile}): "
                         "evaluate them apart, or give --model and --calibration")
    return known.pop() if known and len(names) == 1 else DEFAULT_PROFILE


def default_setup(model: Path | None, calibration: Path | None, repeats: int, seed: int,
                  attack_kinds: Sequence[str] | None = None,
                  drift_mps: float | None = None,
                  profile: str = DEFAULT_PROFILE) -> EvalSetup:
    """An evaluation with ``model`` and ``calibration``; either left None is the one
    bundled for ``profile``."""
    bundled_model, bundled_calibration = bundled_artifacts(profile)
    model_path = model or bundled_model
    calibration_path = calibration or bundled_calibration
    kinds = tuple(attack_kinds) if attack_kinds else attacks.ATTACK_KINDS
    return EvalSetup(model_path, calibration_path, kinds, repeats, seed, drift_mps)


def default_jobs() -> int:
    return max(1, min(len(os.sched_getaffinity(0)), 8))


def finite(x: float) -> float | None:
    return None if x is None or math.isnan(x) else float(x)
