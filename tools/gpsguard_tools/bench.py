"""``gpsguard bench``: the project's performance figures, measured in one run.

One run measures everything in sequence on the same machine. Each timed figure is the best
of ``rounds`` runs (``--rounds``), and where two things are compared they run in turn, A B A B
(``bench_rounds``), so a slow spell of a shared machine hits both. The parts (``--only``
chooses some) and what each measures:

- ``core``: the streaming detection core fed from arrays, numpy against torch per window;
- ``scaling``: the core's cost per epoch for short and long inputs;
- ``evaluate``: ``gpsguard evaluate`` on the Table 2 protocol, wall time and peak memory;
- ``latency``: the daemon's per-epoch latency in a real-time replay;
- ``daemon``: the daemon's CPU and memory in steady state, beside python-can's ``can.logger``
  receiving the same frames in the same run (``bench_steady``), and the memory baselines;
- ``train``: Table 1 training against a naive DataLoader loop.

The modules ``bench_core``, ``bench_daemon`` and ``bench_offline`` say how each is measured.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from gpsguard_tools.bench_rounds import best_figure, best_of_alternating

PARTS = ("core", "scaling", "evaluate", "latency", "daemon", "train")
HEADLINE_KEYS = ("core_x_realtime", "core_vs_torch_ratio", "evaluate_seconds", "latency_p50_ms",
                 "latency_p99_ms", "gps_period_ms", "daemon_cpu_percent",
                 "daemon_vs_can_logger", "daemon_rss_mb", "train_seconds")
TARGETS: dict[str, tuple[str, float]] = {
    "core_x_realtime": (">=", 2000.0), "core_vs_torch_ratio": (">=", 10.0),
    "latency_p99_ms": ("<=", 2.0), "daemon_cpu_percent": ("<=", 2.0),
    "daemon_rss_mb": ("<=", 60.0), "train_seconds": ("<=", 300.0),
}
CORE_SEED = 0
SCALING_SEED = 1
DEFAULT_ROUNDS = 3
DEFAULT_ROUNDS_QUICK = 2


@dataclass(frozen=True)
class BenchPlan:
    """What one run measures, and how much of it (``quick`` shrinks every size)."""

    parts: tuple[str, ...]
    quick: bool
    rounds_chosen: int | None = None
    """``--rounds``; None takes the default."""

    @property
    def core_minutes(self) -> float:
        return 3.0 if self.quick else 10.0

    @property
    def rounds(self) -> int:
        """Runs of each timed figure, the best reported (``bench_rounds``)."""
        if self.rounds_chosen is not None:
            return self.rounds_chosen
        return DEFAULT_ROUNDS_QUICK if self.quick else DEFAULT_ROUNDS

    @property
    def scaling_minutes(self) -> tuple[float, ...]:
        return (1.0, 3.0) if self.quick else (1.0, 10.0, 60.0)

    @property
    def evaluate_size(self) -> tuple[int, float, int]:
        """(sessions, minutes, repeats)."""
        return (1, 5.0, 1) if self.quick else (5, 20.0, 5)

    @property
    def latency_minutes(self) -> float:
        return 1.0 if self.quick else 3.0

    @property
    def steady_seconds(self) -> float:
        return 15.0 if self.quick else 60.0

    @property
    def train_epochs(self) -> tuple[int, int]:
        """(Table 1 epochs, naive-loop epochs timed)."""
        return (2, 1) if self.quick else (200, 3)


Progress = Callable[[str], None]


def stderr_progress() -> Progress:
    """Progress lines on stderr, stamped with the seconds since the run started."""
    start = time.monotonic()

    def say(message: str) -> None:
        print(f"[bench {time.monotonic() - start:7.1f} s] {message}", file=sys.stderr, flush=True)

    return say


def _core(plan: BenchPlan, progress: Progress) -> dict[str, Any]:
    from gpsguard_tools.bench_core import bench_core
    from gpsguard_tools.synth import synthesize_drive

    progress(f"core: numpy and torch loops over a {plan.core_minutes:g}-minute drive, "
             f"{plan.rounds} rounds")
    return bench_core(synthesize_drive(CORE_SEED, plan.core_minutes), plan.rounds)


def _scaling(plan: BenchPlan, progress: Progress) -> dict[str, Any]:
    from gpsguard_tools.bench_core import bench_scaling
    from gpsguard_tools.synth import synthesize_drive

    progress(f"scaling: core over {', '.join(f'{m:g}' for m in plan.scaling_minutes)} minutes")
    return bench_scaling([synthesize_drive(SCALING_SEED, m) for m in plan.scaling_minutes],
                         plan.rounds)


def _evaluate(plan: BenchPlan, progress: Progress) -> dict[str, Any]:
    from gpsguard_tools.bench_offline import PAPER_PROTOCOL, bench_evaluate

    sessions, minutes, repeats = plan.evaluate_size
    # the headline is issue 2's protocol (the paper's attacks); every attack beside it
    runs = best_of_alternating(
        {"paper": lambda: bench_evaluate(sessions, minutes, repeats, progress,
                                         attacks=PAPER_PROTOCOL),
         "every_attack": lambda: bench_evaluate(sessions, minutes, repeats, progress)},
        plan.rounds, lambda run: float(run["wall_seconds"]))
    result = {**runs.best["paper"], "rounds": plan.rounds,
              "runs_wall_seconds": runs.figures["paper"]}
    result["every_attack"] = {**runs.best["every_attack"], "rounds": plan.rounds,
                              "runs_wall_seconds": runs.figures["every_attack"]}
    return result


CONFIGURED_GPS_LATENCY_S = 0.02
"""The second latency run's ``gps.latency_s``: above one CAN period plus its jitter (10 + 4 ms
in the synthetic drives), so the CAN data for a fix is there when the fix arrives."""


def _latency(plan: BenchPlan, progress: Progress) -> dict[str, Any]:
    from gpsguard_tools.bench_daemon import latency

    def plain() -> dict[str, Any]:
        progress(f"latency: the daemon replaying {plan.latency_minutes:g} minutes in real time")
        return latency(plan.latency_minutes)

    def configured() -> dict[str, Any]:
        progress(f"latency: again with gps.latency_s = {CONFIGURED_GPS_LATENCY_S:g}")
        return latency(plan.latency_minutes, gps_latency_s=CONFIGURED_GPS_LATENCY_S)

    runs = best_of_alternating({"plain": plain, "with_gps_latency": configured}, plan.rounds,
                               lambda run: run["write_to_verdict"]["p99_ms"])
    result = {**runs.best["plain"], "rounds": plan.rounds,
              "runs_p99_ms": runs.figures["plain"]}
    result["with_gps_latency"] = {**runs.best["with_gps_latency"],
                                  "runs_p99_ms": runs.figures["with_gps_latency"]}
    return result


def _daemon(plan: BenchPlan, progress: Progress) -> dict[str, Any]:
    from gpsguard_tools.bench_daemon import HEAP_SETTLE_S, WARMUP_S, heap_growth, steady_state
    from gpsguard_tools.bench_service import idle_service, import_baselines

    runs = []
    for i in range(plan.rounds):
        # the daemon and can.logger are measured together, on the same frames, in each run
        progress(f"daemon: {plan.steady_seconds:g} s of 100 Hz CAN + 10 Hz GPS in real time "
                 f"(+{WARMUP_S:g} s warm-up) beside can.logger, run {i + 1} of {plan.rounds}")
        runs.append(steady_state(plan.steady_seconds))
    steady = peer_figures(runs)
    progress(f"daemon: {plan.steady_seconds:g} s again under tracemalloc, from {HEAP_SETTLE_S:g} s on")
    heap = heap_growth(plan.steady_seconds)
    progress("daemon: gpsguard run as its own process, idle")
    service = idle_service()
    # the service's own process cannot be fed over a virtual bus: its memory at rest, plus
    # what the in-process daemon (with the replayer beside it) grew by under load
    estimate = service["peak_rss_mb"] + steady["rss_growth_mb"]
    return {"steady": steady, "heap": heap, "service": service, "baselines": import_baselines(),
            "rss_estimate_mb": estimate}


def peer_figures(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The steady-state runs (the daemon and its peers measured together in each) as one
    report: the run with the daemon's best CPU, each peer's best CPU over the runs, and the
    daemon's best against each peer's best as a ratio (with every run's own ratio)."""
    steady = dict(min(runs, key=lambda run: float(run["daemon_cpu_percent"])))
    steady["rounds"] = len(runs)
    steady["runs_daemon_cpu_percent"] = [run["daemon_cpu_percent"] for run in runs]
    steady["runs_thread_cpu_percent"] = [run["daemon_thread_cpu_percent"] for run in runs]
    best_daemon = float(steady["daemon_cpu_percent"])
    peers: dict[str, Any] = {}
    for name in runs[0].get("peers", {}):
        cpu: list[float | None] = [float(run["peers"][name]["cpu_percent"]) for run in runs]
        best = best_figure(cpu)
        peers[name] = {"best_cpu_percent": best, "runs_cpu_percent": cpu,
                       "daemon_ratio": best_daemon / best if best else None,
                       "runs_daemon_ratio": [run["peers"][name]["daemon_cpu_ratio"]
                                             for run in runs],
                       "frames_logged": [run["peers"][name]["frames_logged"] for run in runs],
                       "how": runs[0]["peers"][name]["how"]}
    steady["peers"] = peers
    return steady


def _train(plan: BenchPlan, progress: Progress) -> dict[str, Any]:
    from gpsguard_tools.bench_offline import bench_training

    epochs, naive_epochs = plan.train_epochs
    return bench_training(epochs, naive_epochs, progress, plan.rounds)


RUNNERS: dict[str, Callable[[BenchPlan, Progress], dict[str, Any]]] = {
    "core": _core, "scaling": _scaling, "evaluate": _evaluate, "latency": _latency,
    "daemon": _daemon, "train": _train,
}


def run_bench(plan: BenchPlan, progress: Progress) -> dict[str, Any]:
    """Every chosen part, in ``PARTS`` order; the full results."""
    results: dict[str, Any] = {"machine": machine(), "quick": plan.quick, "rounds": plan.rounds,
                               "parts": list(plan.parts), "load_average_before": os.getloadavg()}
    start = time.perf_counter()
    for part in PARTS:
        if part in plan.parts:
            results[part] = RUNNERS[part](plan, progress)
    results["bench_seconds"] = time.perf_counter() - start
    # another job on the machine shows here: the figures are only as quiet as the machine was
    results["load_average_after"] = os.getloadavg()
    return results


def headline(results: dict[str, Any]) -> dict[str, float | str | None]:
    """The figures ``--json`` writes: numbers, None for what was not measured."""
    def get(*path: str) -> float | None:
        node: Any = results
        for key in path:
            if not isinstance(node, dict) or key not in node:
                return None
            node = node[key]
        return None if node is None else float(node)

    figures: dict[str, float | str | None] = {
        "core_x_realtime": get("core", "numpy", "x_realtime"),
        "core_vs_torch_ratio": get("core", "ratio"),
        "evaluate_seconds": get("evaluate", "wall_seconds"),
        "latency_p50_ms": get("latency", "write_to_verdict", "p50_ms"),
        "latency_p99_ms": get("latency", "write_to_verdict", "p99_ms"),
        "gps_period_ms": get("latency", "gps_period_ms"),
        "daemon_cpu_percent": get("daemon", "steady", "daemon_cpu_percent"),
        "daemon_vs_can_logger": get("daemon", "steady", "peers", "can.logger", "daemon_ratio"),
        "daemon_rss_mb": get("daemon", "rss_estimate_mb"),
        "train_seconds": get("train", "train_seconds"),
    }
    figures["machine"] = str(results["machine"])
    return figures


def verdict(key: str, value: float | str | None) -> str:
    """'met' / 'MISSED' against the issue's target, '' where there is none."""
    if key not in TARGETS or not isinstance(value, float):
        return ""
    op, target = TARGETS[key]
    met = value >= target if op == ">=" else value <= target
    return f"target {op} {target:g}: {'met' if met else 'MISSED'}"


def machine() -> str:
    """CPU, cores, memory, kernel, VM or not, Python and the numeric libraries' versions."""
    cpuinfo = _read("/proc/cpuinfo")
    model = next((line.split(":", 1)[1].strip() for line in cpuinfo.splitlines()
                  if line.startswith("model name")), platform.processor() or "unknown CPU")
    flags = next((line for line in cpuinfo.splitlines() if line.startswith("flags")), "")
    mem_kb = next((int(line.split()[1]) for line in _read("/proc/meminfo").splitlines()
                   if line.startswith("MemTotal")), 0)
    usable = len(os.sched_getaffinity(0))
    parts = [model, f"{usable} cores", f"{mem_kb / 2**20:.1f} GiB RAM",
             f"{platform.system()} {platform.release()} {platform.machine()}"]
    if " hypervisor" in flags:
        parts.append("virtual machine")
    parts.append(f"{platform.python_implementation()} {platform.python_version()}")
    for package in ("numpy", "torch"):
        try:
            parts.append(f"{package} {metadata.version(package)}")
        except metadata.PackageNotFoundError:
            parts.append(f"no {package}")
    return ", ".join(parts)


def _read(path: str) -> str:
    try:
        return Path(path).read_text()
    except OSError:
        return ""
