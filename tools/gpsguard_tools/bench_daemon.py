"""The daemon under load: per-epoch latency, steady-state CPU and memory.

Each measurement runs in a child process (``python -m gpsguard_tools.bench_daemon``), so none
of the benchmark's own state (torch, the evaluation's arrays) shares the daemon's interpreter.
The child starts the daemon in-process with the demo's harness (``demo.run_scenario``: a
python-can ``virtual`` bus, a pty as the GPS port, the replayer) on a ScaledClock at rate 1.0,
i.e. in real time. A ``virtual`` bus cannot reach another process, so the replayer shares the
daemon's process; what belongs to the daemon is told apart as follows.

Stamps come from wrapping methods of ``Daemon`` in the child only (``_instrumented``, undone
afterwards; the daemon's code knows nothing of it), all on the daemon's own clock:

- ``written``: the replayer hands the epoch's NMEA to ``os.write`` on the pty (``nmea_filter``);
- ``assembled``: the main loop has parsed the epoch (``_on_epoch``);
- ``started``: the epoch's CAN data is there and processing starts (``_process``);
- ``verdict``: the pipeline's Verdict reaches ``_on_verdict``;
- ``sent``: each ALERT/STATUS frame is handed to ``bus.send`` (``Publisher.send``); the demo's listener
  stamps its arrival on the bus.

CPU is the daemon's own threads (main loop, serial reader, CAN receiver) read from their
per-thread CPU clocks; the replayer and the listener are reported beside them, not in them.
The steady-state run (``bench_steady``) measures can.logger and candump beside the daemon.
Memory: the process's RSS (daemon and replayer together, an upper bound) and, in a run of
its own under tracemalloc, the live allocations made by the daemon's code alone.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gpsguard_tools.bench_proc import memory_mb, patched

WARMUP_S = 5.0
"""Skipped at the start: the NMEA reader learns the sentence set, the clock trackers settle."""
HEAVY = ("torch", "matplotlib")
HEAP_SETTLE_S = 75.0
"""Where the heap run starts: by then the freeze-frame buffer (10 s + 2 s lag in the demo's
config) and the consistency check's window of fixes (its longest horizon, 60 s) are full, so
what still grows is growth."""


@dataclass
class _Probe:
    """Stamps (daemon clock, s) keyed by the epoch's UTC time in centiseconds of the day."""

    written: dict[int, float] = field(default_factory=dict)
    assembled: dict[int, float] = field(default_factory=dict)
    started: dict[int, float] = field(default_factory=dict)
    verdict: dict[int, float] = field(default_factory=dict)
    alarm: dict[int, bool] = field(default_factory=dict)
    transitions: list[tuple[str, int]] = field(default_factory=list)
    sent: list[tuple[int, float]] = field(default_factory=list)
    daemon: Any = None
    loop_thread: threading.Thread | None = None
    rss_mb_at_run: float = 0.0


def _key(utc_time_s: float) -> int:
    return round(utc_time_s * 100.0)


def _nmea_key(data: bytes) -> int:
    """The UTC time of the first sentence (hhmmss.ss), as ``_key`` of the parsed epoch."""
    hhmmss = data.split(b",", 2)[1].decode("ascii")
    return _key(int(hhmmss[0:2]) * 3600 + int(hhmmss[2:4]) * 60 + float(hhmmss[4:]))


@contextmanager
def _instrumented(probe: _Probe, stamp_epochs: bool = True) -> Iterator[None]:
    """Wrap the Daemon's methods in this process (restored on exit): ``run`` to find the
    daemon and its thread, and with ``stamp_epochs`` the rest, to stamp every epoch."""
    from gpsguard.runtime.publisher import Publisher
    from gpsguard.runtime.service import Daemon

    names = ("run", "_on_epoch", "_process", "_on_verdict")
    original = {name: getattr(Daemon, name) for name in names}
    original_send = Publisher.send

    def run(self: Any) -> int:
        probe.daemon, probe.loop_thread = self, threading.current_thread()
        probe.rss_mb_at_run = memory_mb()["VmRSS"]
        return int(original["run"](self))

    def on_epoch(self: Any, epoch: Any) -> None:
        probe.assembled.setdefault(_key(epoch.utc_time_s), self.clock.monotonic())
        original["_on_epoch"](self, epoch)

    def process(self: Any, placed: Any) -> None:
        probe.started[_key(placed.epoch.utc_time_s)] = self.clock.monotonic()
        original["_process"](self, placed)

    def on_verdict(self: Any, result: Any, verdict: Any, epoch: Any) -> None:
        key = _key(epoch.utc_time_s)
        probe.verdict[key] = self.clock.monotonic()
        before = self.states.event
        original["_on_verdict"](self, result, verdict, epoch)
        probe.alarm[key] = before is not None or self.states.event is not None
        if (before is None) != (self.states.event is None):
            probe.transitions.append(("onset" if before is None else "clear", key))

    def send(self: Any, msg: Any) -> None:
        probe.sent.append((msg.arbitration_id, probe.daemon.clock.monotonic()))
        original_send(self, msg)

    wrapped: dict[str, Callable[..., Any]] = {"run": run}
    if not stamp_epochs:
        with patched(Daemon, wrapped):
            yield
        return
    wrapped.update(_on_epoch=on_epoch, _process=process, _on_verdict=on_verdict)
    with patched(Daemon, wrapped), patched(Publisher, {"send": send}):
        yield


def _percentiles_ms(seconds: list[float]) -> dict[str, float | int | None]:
    if not seconds:
        return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
    ms = 1e3 * np.asarray(seconds)
    return {"n": int(ms.size), "p50_ms": float(np.percentile(ms, 50)),
            "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())}


def _latency_child(minutes: float, seed: int, out: Path, gps_latency_s: float,
                   socketcan: str | None = None) -> dict[str, Any]:
    from gpsguard.frames import FrameCodec
    from gpsguard_tools.demo import demo_config_text, run_events
    from gpsguard_tools.replay import drive_events
    from gpsguard_tools.replay_cli import ReplayArgumentError, attacked_track, plan_attacks
    from gpsguard_tools.synth import synthesize_drive

    drive = synthesize_drive(seed, minutes)
    # one small-bias attack in the middle: the onset/clear ALERTs and the alarm-time path
    # (a drive too short for the attack's lead-in and lead-out runs clean)
    try:
        specs = plan_attacks(drive, [("small-bias", {"onset": 30.0 * minutes})], seed)
    except ReplayArgumentError:
        specs = []
    probe = _Probe()

    def stamp(t_rel_s: float, data: bytes) -> bytes:
        probe.written[_nmea_key(data)] = t_rel_s
        return data

    def config_text(channel: str, port: str, folder: Path) -> str:
        text = demo_config_text(folder, channel, port)
        if socketcan is not None:
            text = text.replace('interface = "virtual"', 'interface = "socketcan"', 1)
        return text.replace("[gps]\n", f"[gps]\nlatency_s = {gps_latency_s!r}\n", 1)

    # demo.run_scenario, with the receiver's latency set in the daemon's config
    events = list(drive_events(drive, attacked_track(drive, specs, 10.0), FrameCodec()))
    with _instrumented(probe):
        result = run_events(out, 1.0, config_text, events, specs, stamp, announce=False,
                            socketcan=socketcan)
    start = result.start_s
    # after the last CAN frame an epoch can only time out waiting for it: the replay's end
    can_end_s = min(drive.speed_t_s[-1], drive.yaw_t_s[-1]) - start
    keys = [k for k in probe.verdict
            if k in probe.written and WARMUP_S <= probe.written[k] < can_end_s]

    def leg(a: dict[int, float], b: dict[int, float], subset: list[int]) -> list[float]:
        return [b[k] - a[k] for k in subset if k in a and k in b]

    written = {k: t + start for k, t in probe.written.items()}
    alarm = [k for k in keys if probe.alarm.get(k)]
    clean = [k for k in keys if not probe.alarm.get(k)]
    return {
        "minutes": minutes, "seed": seed, "gps_latency_s": gps_latency_s,
        "can_bus": f"socketcan {socketcan}" if socketcan else "python-can virtual",
        "attack": f"small-bias, onset {specs[0].onset_s - start:.1f} s" if specs else None,
        "epochs_written": len(probe.written), "verdicts": len(keys),
        "gps_period_ms": 1e3 * float(np.median(np.diff(sorted(probe.written.values())))),
        "write_to_verdict": _percentiles_ms(leg(written, probe.verdict, keys)),
        "write_to_verdict_clean": _percentiles_ms(leg(written, probe.verdict, clean)),
        "write_to_verdict_alarm": _percentiles_ms(leg(written, probe.verdict, alarm)),
        "write_to_verdict_less_can_wait": _percentiles_ms(
            [a + b for a, b in zip(leg(written, probe.assembled, keys),
                                   leg(probe.started, probe.verdict, keys), strict=True)]),
        "legs": {"nmea_in": _percentiles_ms(leg(written, probe.assembled, keys)),
                 "can_wait": _percentiles_ms(leg(probe.assembled, probe.started, keys)),
                 "compute": _percentiles_ms(leg(probe.started, probe.verdict, keys))},
        "alert_frames": _transition_frames(probe, written, result.capture.alerts),
        "bus": _bus_leg(probe, result.capture),
        "outcomes": [o.__dict__ for o in result.outcomes], "false_alarms": result.false_alarms,
        "replay_late_ms": 1e3 * float(result.facts["replay_late_s"]),
        "replay_skipped_frames": result.facts["replay_skipped_frames"],
        "replay_gaps": len(result.facts["replay_gaps"]),
    }


def _transition_frames(probe: _Probe, written: dict[int, float],
                       alerts: list[tuple[float, dict[str, Any]]]) -> list[dict[str, Any]]:
    """NMEA write → arrival on the bus of each onset and clear ALERT (the frames an epoch causes)."""
    frames = []
    for kind, key in probe.transitions:
        t_verdict = probe.verdict[key]
        active = kind == "onset"
        arrival = next((t for t, sig in alerts if t >= t_verdict and bool(sig["ACTIVE"]) is active),
                       None)
        if arrival is not None and key in written:
            frames.append({"kind": kind, "write_to_frame_ms": 1e3 * (arrival - written[key]),
                           "verdict_to_frame_ms": 1e3 * (arrival - t_verdict)})
    return frames


def _bus_leg(probe: _Probe, capture: Any) -> dict[str, Any]:
    """``bus.send`` → arrival at the listener for every ALERT and STATUS frame."""
    delays = []
    for frame_id, arrived in ((capture.codec.alert_id, capture.alerts),
                              (capture.codec.status_id, capture.status)):
        sent = [t for i, t in probe.sent if i == frame_id]
        delays += [a - s for (a, _), s in zip(arrived, sent, strict=False)]
    return _percentiles_ms(delays)


def _thread_cpu_s(threads: list[threading.Thread]) -> dict[str, float]:
    """CPU seconds so far of each live thread, by name (a repeated name gets its index)."""
    out = {}
    for i, thread in enumerate(threads):
        if thread.ident is not None and thread.is_alive():
            name = thread.name if thread.name not in out else f"{thread.name} #{i}"
            out[name] = time.clock_gettime(time.pthread_getcpuclockid(thread.ident))
    return out


def _heap_child(seconds: float, seed: int, out: Path,
                settle_s: float = HEAP_SETTLE_S) -> dict[str, Any]:
    """Growth of what the daemon's code allocated and still holds (tracemalloc).

    Allocations count by where they were made: a line of the ``gpsguard`` package. One frame
    of traceback only, so that the replay keeps real time under tracing.
    """
    import tracemalloc

    from gpsguard_tools.demo import run_scenario
    from gpsguard_tools.synth import synthesize_drive

    drive = synthesize_drive(seed, (settle_s + seconds + 3.0) / 60.0)
    # frames.py left out: the harness builds the replayed frames and decodes the listener's
    # with the same codec, and the daemon keeps none of the frames it sends
    own = [tracemalloc.Filter(True, "*/gpsguard/*"),
           tracemalloc.Filter(False, "*/gpsguard/frames.py")]
    snapshots: dict[str, tuple[float, Any, float]] = {}

    def sample(t_rel_s: float, data: bytes) -> bytes:
        for name, at in (("start", settle_s), ("end", settle_s + seconds)):
            if t_rel_s >= at and name not in snapshots:
                snapshots[name] = (t_rel_s, tracemalloc.take_snapshot().filter_traces(own),
                                   memory_mb()["VmRSS"])
                break
        return data

    tracemalloc.start(1)
    try:
        run_scenario(out, 1.0, drive, [], sample, announce=False)
    finally:
        tracemalloc.stop()
    (t0, first, rss0), (t1, last, rss1) = snapshots["start"], snapshots["end"]

    def kib(snapshot: Any) -> float:
        return sum(st.size for st in snapshot.statistics("filename")) / 1024.0

    growth = last.compare_to(first, "lineno")[:3]
    return {"seconds": t1 - t0, "daemon_heap_kib_at_start": kib(first),
            "daemon_heap_kib_at_end": kib(last),
            "daemon_heap_growth_kib_per_min": 60.0 * (kib(last) - kib(first)) / (t1 - t0),
            "largest_growth": [{"where": str(st.traceback[0]), "kib": st.size_diff / 1024.0}
                               for st in growth],
            "rss_mb_at_start": rss0, "rss_mb_at_end": rss1}


def _child(kind: str, value: float, seed: int, gps_latency_s: float,
           settle_s: float = HEAP_SETTLE_S, socketcan: str | None = None,
           peers: bool = True) -> dict[str, Any]:
    from gpsguard_tools.bench_steady import steady_child

    with tempfile.TemporaryDirectory(prefix=f"gpsguard-bench-{kind}-") as tmp:
        if kind == "latency":
            return _latency_child(value, seed, Path(tmp), gps_latency_s, socketcan)
        if kind == "heap":
            return _heap_child(value, seed, Path(tmp), settle_s)
        return steady_child(value, seed, Path(tmp), socketcan, peers)


def _run_child(kind: str, value: float, seed: int, gps_latency_s: float = 0.0,
               settle_s: float = HEAP_SETTLE_S, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    command = [sys.executable, "-m", "gpsguard_tools.bench_daemon", kind, str(value), str(seed),
               "--gps-latency-s", str(gps_latency_s), "--settle-s", str(settle_s), *extra]
    done = subprocess.run(command, capture_output=True, text=True, timeout=3600)
    if done.returncode != 0:
        raise RuntimeError(f"bench child {kind} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def latency(minutes: float, seed: int = 7, gps_latency_s: float = 0.0) -> dict[str, Any]:
    """Per-epoch latency over a ``minutes``-long real-time replay with one small-bias attack;
    ``gps_latency_s`` is the daemon's ``gps.latency_s`` (the replayer's receiver has none)."""
    return _run_child("latency", minutes, seed, gps_latency_s)


def steady_state(seconds: float, seed: int = 8, socketcan: str | None = None,
                 peers: bool = True) -> dict[str, Any]:
    """CPU and memory over ``seconds`` of 100 Hz speed + 100 Hz yaw rate + 10 Hz GPS, and
    with ``peers`` the CPU of can.logger (and candump on SocketCAN) on the same frames
    (``bench_steady``)."""
    extra = (("--socketcan", socketcan) if socketcan else ()) + (() if peers else ("--no-peers",))
    return _run_child("steady", seconds, seed, extra=extra)


def heap_growth(seconds: float, seed: int = 8, settle_s: float = HEAP_SETTLE_S) -> dict[str, Any]:
    """How much the daemon's own live allocations grow over ``seconds`` of steady input,
    from ``settle_s`` into the replay on."""
    return _run_child("heap", seconds, seed, settle_s=settle_s)


def main(argv: list[str] | None = None) -> int:
    """Child entry: ``latency MINUTES SEED [--gps-latency-s S] [--socketcan IFACE]``,
    ``steady SECONDS SEED [--socketcan IFACE] [--no-peers]``,
    ``heap SECONDS SEED [--settle-s S]``;
    the result as one line of JSON on stdout."""
    parser = argparse.ArgumentParser(prog="python -m gpsguard_tools.bench_daemon")
    parser.add_argument("kind", choices=("latency", "steady", "heap"))
    parser.add_argument("value", type=float)
    parser.add_argument("seed", type=int)
    parser.add_argument("--gps-latency-s", type=float, default=0.0,
                        help="latency: the daemon's gps.latency_s")
    parser.add_argument("--settle-s", type=float, default=HEAP_SETTLE_S,
                        help="heap: where the measured stretch starts (s into the replay)")
    parser.add_argument("--socketcan", metavar="IFACE", default=None,
                        help="latency, steady: replay over this SocketCAN interface (vcan0) "
                             "instead of a python-can virtual bus")
    parser.add_argument("--no-peers", action="store_true",
                        help="steady: the daemon alone, without can.logger and candump")
    args = parser.parse_args(argv)
    result = _child(args.kind, args.value, args.seed, args.gps_latency_s, args.settle_s,
                    args.socketcan, not args.no_peers)
    result["child_peak_rss_mb"] = memory_mb()["VmHWM"]
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
