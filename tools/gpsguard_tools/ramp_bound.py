"""How early can a ramp be seen: the earliest epoch any detector could flag each ramped attack.

For every run of the evaluation protocol (the same seeded draws as ``gpsguard evaluate``)
this finds the first epoch at or after the onset that *some* detector with at most one
false alarm per hour could flag, and so the most the paper's per-epoch label lets any
detector reach: every attacked epoch before that one is missed, every later one flagged,
no false positive. Two lower bounds on the delay, the later of which applies:

- **noise** (every ramp): an oracle that knows the true track, the onset and the ramp's
  shape exactly is left with the GPS noise alone (white, σ per axis, the epoch fixes'
  own, measured from standstill displacements). Its best test of "this ramp has begun" is
  the matched filter on the offsets o_k of the epochs since the onset: N(0, 1) on clean
  data, N(√(Σ|o_k|²)/σ, 1) under the ramp. It may flag once √(Σ|o_k|²)/σ reaches
  z = Φ⁻¹(1 − 1/N), N the epochs in an hour (one test per epoch, ≤ 1 false alarm per hour;
  at that point it detects half the time).
- **crawl** (stop): wheel-speed sensors read 0 below a cut-off, so a standing car's
  speedometer allows any true speed below v0 = cut-off / (1 + scale error); every real
  stop and drive-off passes through those speeds with the speedometer at 0. Until the
  spoofed speed exceeds v0 the fake drive-off is a motion the car could really be making,
  and a detector that must stay quiet on real drive-offs cannot flag it. The cut-off and
  scale are the session's own (``gpsguard_session.json`` of a synthetic drive), the most a
  detector could learn about its car; without that file only the noise bound is given.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gpsguard_tools import attacks, hdd
from gpsguard_tools.evaluate import _en, attack_track
from gpsguard_tools.prepare import EPOCH_S, PreparedDrive, epoch_fixes, prepare_drive

RAMPED = ("turn-by-turn", "stop", "overshoot")
EPOCHS_PER_HOUR = 3600.0 / EPOCH_S
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class RunBound:
    """The earliest flaggable epoch of one attack run, and what it leaves reachable."""

    kind: str
    session: str
    repeat: int
    attacked_epochs: int
    scored_epochs: int
    noise_delay_s: float
    crawl_delay_s: float | None
    """stop only, and only with the session's sensor record; None otherwise."""
    missed_epochs: int
    """Attacked epochs before the earliest flaggable one."""

    @property
    def delay_s(self) -> float:
        return max(self.noise_delay_s, self.crawl_delay_s or 0.0)

    @property
    def best_sensitivity(self) -> float:
        return 1.0 - self.missed_epochs / self.attacked_epochs

    @property
    def best_accuracy(self) -> float:
        return 1.0 - self.missed_epochs / self.scored_epochs


def noise_z(epochs_per_hour: float = EPOCHS_PER_HOUR) -> float:
    """The matched filter's level for at most one false alarm per hour, one test per epoch."""
    return NormalDist().inv_cdf(1.0 - 1.0 / epochs_per_hour)


def epoch_noise_m(prepared: PreparedDrive, clean_en: NDArray[np.float64],
                  has_fix: NDArray[np.bool_]) -> float:
    """σ per axis of the epoch fixes, from fix-to-fix displacements while standing (robust
    to the crawl at the ends of a standstill: median absolute deviation)."""
    still = np.array([m is not None and m.stationary for m in prepared.motions])
    pair = still[1:] & has_fix[1:] & has_fix[:-1]
    d = np.diff(clean_en, axis=0)[pair].ravel()
    if d.size < 20:
        raise ValueError(f"{prepared.name}: too few standstill fixes to measure the GPS noise")
    return float(MAD_TO_SIGMA * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def crawl_speed_mps(session_dir: Path) -> float | None:
    """v0: the largest true speed the session's speedometer reads as 0 (None: not recorded)."""
    meta = session_dir / "gpsguard_session.json"
    if not meta.is_file():
        return None
    speedometer = json.loads(meta.read_text()).get("sensor_errors", {}).get("speedometer")
    if not speedometer:
        return None
    return float(speedometer["zero_below_kmh"]) / 3.6 / (1.0 + float(speedometer["scale_error"]))


def stop_speed_mps(spec: attacks.AttackSpec, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """The spoofed speed of a stop attack (its cosine ramp), 0 before the onset."""
    tau = np.clip(t_s - spec.onset_s, 0.0, spec.ramp_s)
    speed: NDArray[np.float64] = 0.5 * spec.magnitude * (1.0 - np.cos(np.pi * tau / spec.ramp_s))
    return speed


def session_bounds(path: Path, index: int, kinds: Sequence[str], repeats: int,
                   seed: int) -> list[RunBound]:
    """The bounds of every run of ``kinds`` on one session (evaluate's draws)."""
    drive, _ = hdd.read_drive(path)
    prepared = prepare_drive(drive)
    clean = epoch_fixes(prepared, prepared.gps_east_m, prepared.gps_north_m)
    has_fix = np.array([f is not None for f in clean])
    clean_en = _en(clean)
    sigma = epoch_noise_m(prepared, clean_en, has_fix)
    v0 = crawl_speed_mps(Path(path))
    track = attack_track(prepared)
    still = attacks.still_at(track, prepared.gps_t_s)
    z = noise_z()
    t = prepared.epoch_t_s
    out = []
    for kind in kinds:
        kind_index = attacks.ATTACK_KINDS.index(kind)
        for repeat in range(repeats):
            rng = np.random.default_rng([seed, index, kind_index, repeat])
            spec = attacks.draw_attack(kind, track, rng)
            if spec is None:
                continue
            oe, on = attacks.offsets(spec, prepared.gps_t_s, prepared.gps_east_m,
                                     prepared.gps_north_m, still)
            spoofed_en = _en(epoch_fixes(prepared, prepared.gps_east_m + oe,
                                         prepared.gps_north_m + on))
            attacked = attacks.epoch_labels(clean_en, spoofed_en, has_fix).attacked
            offset = np.where(has_fix[:, None], spoofed_en - clean_en, 0.0)
            after = t >= spec.onset_s - 1e-9
            evidence = np.sqrt(np.cumsum(np.where(after, (offset ** 2).sum(axis=1), 0.0)))
            noise_first = _first(after & has_fix & (evidence >= z * sigma), t.size)
            first = noise_first
            crawl_delay = None
            if kind == "stop" and v0 is not None:
                crawl = _first(after & has_fix & (stop_speed_mps(spec, t) > v0), t.size)
                crawl_delay = float(t[min(crawl, t.size - 1)] - spec.onset_s)
                first = max(first, crawl)
            out.append(RunBound(kind, prepared.name, repeat, int(attacked.sum()),
                                int(has_fix.sum()),
                                float(t[min(noise_first, t.size - 1)] - spec.onset_s),
                                crawl_delay, int(attacked[:first].sum())))
    return out


def _first(mask: NDArray[np.bool_], default: int) -> int:
    hits = np.flatnonzero(mask)
    return int(hits[0]) if hits.size else default


def summary(bounds: Sequence[RunBound]) -> dict[str, dict[str, Any]]:
    """Per attack: runs, median delay bounds, mean best sensitivity and accuracy."""
    result: dict[str, dict[str, Any]] = {}
    for kind in dict.fromkeys(b.kind for b in bounds):
        runs = [b for b in bounds if b.kind == kind]
        crawl = [b.crawl_delay_s for b in runs if b.crawl_delay_s is not None]
        result[kind] = {
            "runs": len(runs),
            "median_delay_s": float(np.median([b.delay_s for b in runs])),
            "median_noise_delay_s": float(np.median([b.noise_delay_s for b in runs])),
            "median_crawl_delay_s": float(np.median(crawl)) if crawl else None,
            "mean_missed_epochs": float(np.mean([b.missed_epochs for b in runs])),
            "best_sensitivity": float(np.mean([b.best_sensitivity for b in runs])),
            "best_accuracy": float(np.mean([b.best_accuracy for b in runs])),
        }
    return result
