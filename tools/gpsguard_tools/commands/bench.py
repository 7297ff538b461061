"""gpsguard bench: throughput, latency, CPU, memory and training time, measured in one run."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from gpsguard.commands.output import add_json_arguments, write_json
from gpsguard_tools.bench import (
    DEFAULT_ROUNDS,
    DEFAULT_ROUNDS_QUICK,
    HEADLINE_KEYS,
    PARTS,
    BenchPlan,
    headline,
    run_bench,
    stderr_progress,
    verdict,
)


def _parts(text: str) -> tuple[str, ...]:
    chosen = tuple(p.strip() for p in text.split(",") if p.strip())
    unknown = [p for p in chosen if p not in PARTS]
    if unknown or not chosen:
        raise argparse.ArgumentTypeError(f"unknown part(s) {', '.join(unknown) or '(none)'}; "
                                         f"known: {', '.join(PARTS)}")
    return chosen


def _rounds(text: str) -> int:
    try:
        rounds = int(text)
    except ValueError:
        rounds = 0
    if rounds < 1:
        raise argparse.ArgumentTypeError(f"--rounds must be a whole number of at least 1, "
                                         f"not {text!r}")
    return rounds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_json_arguments(parser, "the headline figures (and the machine)")
    parser.add_argument("--details-out", type=Path, default=None, metavar="PATH",
                        help="write every measured figure as JSON to PATH")
    parser.add_argument("--quick", action="store_true",
                        help="small sizes (a couple of minutes in all); not for reporting")
    parser.add_argument("--only", type=_parts, default=PARTS, metavar="PART[,PART...]",
                        help=f"measure only these parts ({', '.join(PARTS)}; default all)")
    parser.add_argument("--rounds", type=_rounds, default=None, metavar="N",
                        help=f"runs of each timed figure, alternating where two are compared; "
                             f"the best is reported (default {DEFAULT_ROUNDS}, "
                             f"{DEFAULT_ROUNDS_QUICK} with --quick)")


def run(args: argparse.Namespace) -> int:
    plan = BenchPlan(tuple(args.only), bool(args.quick), getattr(args, "rounds", None))
    results = run_bench(plan, stderr_progress())
    figures = headline(results)
    print(json.dumps(figures, indent=2) if args.json else summary(results, figures))
    if args.json_out:
        write_json(args.json_out, figures)
    if args.details_out:
        write_json(args.details_out, results)
    return 0


def summary(results: dict[str, Any], figures: dict[str, Any]) -> str:
    """The headline figures with their targets, then each part's supporting figures."""
    lines = [f"gpsguard bench{' --quick' if results['quick'] else ''} on {results['machine']}",
             f"each timed figure: the best of {results['rounds']} runs, alternating where two "
             f"are compared", ""]
    for key in HEADLINE_KEYS:
        value = figures[key]
        shown = "not measured" if value is None else f"{value:,.2f}"
        lines.append(f"  {key:<22} {shown:>14}   {verdict(key, value)}")
    for part in ("core", "scaling", "evaluate", "latency", "daemon", "train"):
        if part in results:
            lines += ["", *_DETAILS[part](results[part])]
    lines.append(f"\n(bench took {results['bench_seconds']:.0f} s)")
    return "\n".join(lines)


def _core(r: dict[str, Any]) -> list[str]:
    s = r["stages_us_per_epoch"]
    return [f"core ({r['input_s'] / 60:.0f} min drive, best of {r['rounds']}): numpy "
            f"{r['numpy']['epoch_us']:.1f} µs/epoch = {r['numpy']['samples_per_s']:,.0f} "
            f"samples/s; torch per window {r['torch']['epoch_us']:.1f} µs/epoch; loop ratio "
            f"{r['ratio']:.2f}, predictor alone {r['predictor_ratio']:.2f}",
            f"  stages (µs/epoch): front end {s['front_end_us']:.1f}, MLP numpy "
            f"{s['mlp_numpy_us']:.1f} / torch {s['mlp_torch_us']:.1f}, monitor {s['monitor_us']:.1f}"]


def _scaling(r: dict[str, Any]) -> list[str]:
    points = ", ".join(f"{p['minutes']:.0f} min {p['epoch_us']:.1f} µs" for p in r["points"])
    return [f"scaling (µs/epoch, best of {r['rounds']} each): {points}; spread "
            f"{r['per_epoch_spread']:.2f}; memory held "
            f"after {r['points'][-1]['minutes']:.0f} min less after the first tenth: "
            f"{r['heap_growth_kib']:+.1f} KiB"]


def _evaluate(r: dict[str, Any]) -> list[str]:
    lines = []
    for label, run in (("the paper's attacks", r), ("every attack", r.get("every_attack"))):
        if run:
            lines.append(f"evaluate, {label} ({run['sessions']} × {run['minutes']:g} min, "
                         f"{run['repeats']} repeats, {run['jobs']} jobs, best of {run['rounds']}: "
                         f"{_runs(run['runs_wall_seconds'])} s): {run['wall_seconds']:.1f} s "
                         f"wall ({run['protocol_seconds']:.1f} s protocol), {run['epochs']:,} epochs, "
                         f"{run['epochs_per_second_per_core']:,.0f} epochs/s/core, peak RSS "
                         f"{run['peak_rss_mb']:.0f} MB")
    return lines


def _ms(d: dict[str, Any]) -> str:
    if not d["n"]:
        return "n/a"
    return f"p50 {d['p50_ms']:.2f} / p99 {d['p99_ms']:.2f} / max {d['max_ms']:.2f} ms"


def _runs(values: list[float | None]) -> str:
    return ", ".join("n/a" if v is None else f"{v:.2f}" for v in values)


def _latency(r: dict[str, Any]) -> list[str]:
    legs = r["legs"]
    frames = ", ".join(f"{f['kind']} {f['write_to_frame_ms']:.2f} ms" for f in r["alert_frames"])
    lines = [f"latency ({r['verdicts']} epochs, best p99 of {r['rounds']}: "
             f"{_runs(r['runs_p99_ms'])} ms): NMEA written → verdict {_ms(r['write_to_verdict'])}",
             f"  of which NMEA in {_ms(legs['nmea_in'])}; waiting for CAN {_ms(legs['can_wait'])}; "
             f"compute {_ms(legs['compute'])}",
             f"  without the CAN wait {_ms(r['write_to_verdict_less_can_wait'])}; "
             f"bus send → received {_ms(r['bus'])}",
             f"  onset/clear ALERT frames, NMEA written → received: {frames or 'none'}"]
    configured = r.get("with_gps_latency")
    if configured:
        lines.append(f"  with gps.latency_s = {configured['gps_latency_s']:g}: NMEA written → "
                     f"verdict {_ms(configured['write_to_verdict'])}; waiting for CAN "
                     f"{_ms(configured['legs']['can_wait'])}")
    return lines


def _ratio(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}×"


def _daemon(r: dict[str, Any]) -> list[str]:
    s, svc, b, h = r["steady"], r["service"], r["baselines"], r["heap"]
    threads = ", ".join(f"{name.split(' for ')[0]} {pct:.2f} %"
                        for name, pct in s["daemon_thread_cpu_percent"].items())
    spread = f"best of {s['rounds']}: {_runs(s['runs_daemon_cpu_percent'])} %; "
    peers = [f"  beside it on the same frames, {name} ({p['how']}): best CPU "
             f"{p['best_cpu_percent']:.2f} % (runs {_runs(p['runs_cpu_percent'])} %), "
             f"daemon / {name} {_ratio(p['daemon_ratio'])} (each run "
             f"{', '.join(_ratio(x) for x in p['runs_daemon_ratio'])}), frames logged "
             f"{', '.join(str(n) for n in p['frames_logged'])} of {s['can_frames']} replayed"
             for name, p in s["peers"].items()]
    return [f"daemon steady state ({s['seconds']:.0f} s, {s['can_bus']}): CPU "
            f"{s['daemon_cpu_percent']:.2f} % of a core ({spread}{threads}); whole process "
            f"with the replayer {s['process_cpu_percent']:.2f} %", *peers,
            f"  RSS (daemon + replayer) {s['rss_mb_at_start']:.1f} → {s['rss_mb_at_end']:.1f} MB, "
            f"peak {s['peak_rss_mb']:.1f} MB, +{s['rss_growth_mb']:.1f} MB since the daemon started; "
            f"torch/matplotlib loaded: {s['heavy_modules'] or 'no'}",
            f"  gpsguard run, idle: RSS {svc['rss_mb']:.1f} MB, CPU {svc['idle_cpu_percent']:.2f} %; "
            f"under load ≈ {svc['peak_rss_mb']:.1f} + {s['rss_growth_mb']:.1f} = "
            f"{r['rss_estimate_mb']:.1f} MB",
            f"  daemon's own live allocations (tracemalloc): {h['daemon_heap_kib_at_start']:.0f} → "
            f"{h['daemon_heap_kib_at_end']:.0f} KiB, {h['daemon_heap_growth_kib_per_min']:+.1f} KiB/min",
            f"  baselines: "
            f"interpreter {b['interpreter_mb']:.1f} MB, + numpy {b['numpy_mb']:.1f} MB, "
            f"+ runtime imports {b['runtime_imports_mb']:.1f} MB"]


def _train(r: dict[str, Any]) -> list[str]:
    return [f"training ({r['epochs']} epochs, batch {r['batch_size']}, {r['train_windows']:,} "
            f"windows, best of {r['rounds']}: {_runs(r['runs_train_seconds'])} s): "
            f"{r['train_seconds']:.1f} s, {r['samples_per_s']:,.0f} samples/s; naive "
            f"DataLoader loop {r['naive_seconds_per_epoch']:.2f} s/epoch ({r['naive_epochs_timed']} "
            f"timed) → {r['naive_seconds_extrapolated']:.0f} s extrapolated, {r['speedup']:.1f}× slower"]


_DETAILS = {"core": _core, "scaling": _scaling, "evaluate": _evaluate, "latency": _latency,
            "daemon": _daemon, "train": _train}
