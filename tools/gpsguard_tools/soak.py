"""The soak: a long synthetic drive replayed into the in-process daemon as fast as it keeps up.

``python -m gpsguard_tools.soak --minutes 60 --speed 8 --json-out soak.json`` runs the demo's
harness (``demo.run_events``: a python-can ``virtual`` bus, a pty as the GPS port, the
replayer) on a ScaledClock ``--speed`` times faster than real time, streaming the drive's
events lazily so that the harness itself holds nothing per event. Every ``--sample-s`` of
drive time it reads, from the replayer's thread:

- the process's RSS (daemon, replayer and listener together: an upper bound of the daemon's);
- the daemon's input queue length, the epochs waiting for CAN, the freeze-frame buffer.

Per epoch it takes the main loop's CPU time (``time.thread_time``) spent in ``_process``
(the pipeline, the monitor, the verdict, the frames out), into arrays sized before the run.
Frames lost = frames the replayer sent − frames the daemon's main loop handled. The listener
on the bus keeps counts, not frames (``CountingCapture``), so its memory stays flat too.
RSS growth is measured from the end of the warm-up (``--warmup-min``: the NMEA reader and
the clock trackers have settled, the freeze-frame buffer is full) to the largest sample after.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from gpsguard.frames import CounterChecker, FrameCodec
from gpsguard.runtime.clock import ScaledClock
from gpsguard_tools.bench_proc import memory_mb, patched
from gpsguard_tools.demo import AlertCapture

BLOCK_MIN = 10.0
"""Per-epoch CPU is compared between blocks of this many minutes of drive time."""


class CountingCapture(AlertCapture):
    """A bus listener that keeps counts only: STATUS by state, counter and CRC checks, the
    ALERT frames where ACTIVE changes (so ``onsets`` works as ``AlertCapture``'s)."""

    def __init__(self, codec: FrameCodec, clock: ScaledClock) -> None:
        super().__init__(codec, clock)
        self.status_states: Counter[int] = Counter()
        self.status_count = 0
        self.alert_count = 0
        self.crc_failures = 0
        self.checkers = {codec.status_id: CounterChecker(), codec.alert_id: CounterChecker()}
        self._active = False

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id not in self.checkers:
            return
        signals = self.codec.decode(msg)
        if not signals["crc_ok"]:
            self.crc_failures += 1
        else:
            self.checkers[msg.arbitration_id].check(int(signals["COUNTER"]))
        if msg.arbitration_id == self.codec.status_id:
            self.status_count += 1
            self.status_states[int(signals["STATE"])] += 1
            return
        self.alert_count += 1
        if bool(signals["ACTIVE"]) != self._active:
            self._active = bool(signals["ACTIVE"])
            self.alerts.append((self.clock.monotonic(), signals))

    @property
    def status_frames(self) -> int:
        return self.status_count

    @property
    def alert_frames(self) -> int:
        return self.alert_count


@dataclass
class _Meter:
    """Filled during the run; every array is allocated before it starts."""

    samples: int
    epochs: int
    t_rel_s: np.ndarray = field(init=False)
    rss_mb: np.ndarray = field(init=False)
    queue_len: np.ndarray = field(init=False)
    waiting: np.ndarray = field(init=False)
    freeze_frames: np.ndarray = field(init=False)
    epoch_cpu_s: np.ndarray = field(init=False)
    epoch_t_rel_s: np.ndarray = field(init=False)
    n_samples: int = 0
    n_epochs: int = 0
    frames_handled: int = 0
    daemon: Any = None

    def __post_init__(self) -> None:
        self.t_rel_s, self.rss_mb = np.zeros(self.samples), np.zeros(self.samples)
        self.queue_len = np.zeros(self.samples, dtype=np.int64)
        self.waiting = np.zeros(self.samples, dtype=np.int64)
        self.freeze_frames = np.zeros(self.samples, dtype=np.int64)
        self.epoch_cpu_s, self.epoch_t_rel_s = np.zeros(self.epochs), np.zeros(self.epochs)


@contextmanager
def _metered(meter: _Meter, start_s: float) -> Iterator[None]:
    """Wrap three Daemon methods in this process (restored on exit) to find the daemon, time
    each epoch's processing on the main loop's CPU clock and count the frames it handles."""
    from gpsguard.runtime.service import Daemon

    original = {name: getattr(Daemon, name) for name in ("run", "_process", "_on_can")}

    def run(self: Any) -> int:
        meter.daemon = self
        return int(original["run"](self))

    def process(self: Any, placed: Any) -> None:
        t0 = time.thread_time()
        original["_process"](self, placed)
        if meter.n_epochs < meter.epochs:
            meter.epoch_cpu_s[meter.n_epochs] = time.thread_time() - t0
            meter.epoch_t_rel_s[meter.n_epochs] = placed.t_s - start_s
            meter.n_epochs += 1

    def on_can(self: Any, msg: Any, receipt_s: float) -> None:
        meter.frames_handled += 1
        original["_on_can"](self, msg, receipt_s)

    with patched(Daemon, {"run": run, "_process": process, "_on_can": on_can}):
        yield


def soak(minutes: float, speed: float, seed: int, out: Path, sample_s: float = 10.0,
         warmup_min: float = 5.0) -> dict[str, Any]:
    """Run the soak; the figures as a dict (see the module docstring)."""
    from gpsguard_tools.demo import demo_config_text, run_events
    from gpsguard_tools.replay import drive_events, gps_track
    from gpsguard_tools.synth import synthesize_drive

    drive = synthesize_drive(seed, minutes)
    track = gps_track(drive, 10.0)
    start_s = min(float(drive.speed_t_s[0]), float(drive.yaw_t_s[0]), float(track.t_s[0]))
    meter = _Meter(int(minutes * 60.0 / sample_s) + 10, track.t_s.size + 10)
    events = drive_events(drive, track, FrameCodec())
    next_sample = [0.0]

    def sample(t_rel_s: float, data: bytes) -> bytes:
        d = meter.daemon
        if t_rel_s >= next_sample[0] and d is not None and meter.n_samples < meter.samples:
            i = meter.n_samples
            meter.t_rel_s[i], meter.rss_mb[i] = t_rel_s, memory_mb()["VmRSS"]
            meter.queue_len[i], meter.waiting[i] = len(d.mailbox), len(d.gate)
            meter.freeze_frames[i] = d.recorder.freeze.buffered[0]
            meter.n_samples += 1
            next_sample[0] += sample_s
        return data

    def config_text(channel: str, port: str, folder: Path) -> str:
        return demo_config_text(folder, channel, port)

    captured: list[CountingCapture] = []

    def make_capture(codec: FrameCodec, clock: ScaledClock) -> AlertCapture:
        captured.append(CountingCapture(codec, clock))
        return captured[0]

    wall0, cpu0 = time.monotonic(), time.process_time()
    with _metered(meter, start_s):
        result = run_events(out, speed, config_text, events, [], sample, announce=False,
                            make_capture=make_capture)
    wall_s, cpu_s = time.monotonic() - wall0, time.process_time() - cpu0
    return _figures(meter, result, captured[0], minutes, speed, warmup_min, wall_s, cpu_s)


def _figures(meter: _Meter, result: Any, capture: CountingCapture, minutes: float, speed: float,
             warmup_min: float, wall_s: float, cpu_s: float) -> dict[str, Any]:
    d = meter.daemon
    n = meter.n_samples
    t, rss = meter.t_rel_s[:n], meter.rss_mb[:n]
    after = t >= warmup_min * 60.0
    rss_at_warmup = float(rss[after][0]) if after.any() else float("nan")
    cpu, et = meter.epoch_cpu_s[:meter.n_epochs], meter.epoch_t_rel_s[:meter.n_epochs]
    blocks = []
    for b0 in np.arange(0.0, minutes, BLOCK_MIN):
        keep = (et >= b0 * 60.0) & (et < (b0 + BLOCK_MIN) * 60.0)
        if keep.any():
            blocks.append({"from_min": float(b0), "epochs": int(keep.sum()),
                           "median_ms": 1e3 * float(np.median(cpu[keep])),
                           "p99_ms": 1e3 * float(np.percentile(cpu[keep], 99))})
    medians = [b["median_ms"] for b in blocks]
    return {
        "minutes": minutes, "speed": speed, "wall_s": wall_s, "process_cpu_s": cpu_s,
        "can_frames_sent": result.facts["frames"], "can_frames_handled": meter.frames_handled,
        "can_frames_lost": result.facts["frames"] - meter.frames_handled,
        "gps_epochs_sent": result.facts["epochs"], "epochs_processed": meter.n_epochs,
        "queue_dropped": d.mailbox.dropped, "loop_lag": d.scheduler.lag,
        "daemon_counters": dict(d.counters.extra), "bad_can": dict(d.decoder.bad),
        "bad_nmea": d.nmea.stats.bad_sentences,
        "queue_len_max": int(meter.queue_len[:n].max()), "waiting_max": int(meter.waiting[:n].max()),
        "freeze_frames_max": int(meter.freeze_frames[:n].max()),
        "rss_mb_at_warmup": rss_at_warmup,
        "rss_mb_max_after_warmup": float(rss[after].max()) if after.any() else float("nan"),
        "rss_growth_mb": float(rss[after].max() - rss_at_warmup) if after.any() else float("nan"),
        "rss_mb_first_sample": float(rss[0]) if n else float("nan"),
        "rss_mb_every_5_min": [(round(float(a) / 60.0, 1), round(float(b), 2))
                               for a, b in zip(t[::30], rss[::30], strict=True)],
        "epoch_cpu_blocks": blocks,
        "epoch_cpu_last_over_first_median": (medians[-1] / medians[0]) if medians else None,
        "status_frames": capture.status_frames,
        "status_states": {str(k): v for k, v in sorted(capture.status_states.items())},
        "frame_crc_failures": capture.crc_failures,
        "frame_counter_lost": sum(c.lost_total for c in capture.checkers.values()),
        "alert_frames": capture.alert_frames, "false_alarms": result.false_alarms,
        "replay_late_s_max": result.facts["replay_late_s"],
        "threads_alive_after": [th.name for th in threading.enumerate()
                                if th.name in ("can-receive", "gps-serial", "gpsguard-daemon")],
    }


SUMMARY = (("can_frames_sent", "{:,}"), ("can_frames_lost", "{}"), ("queue_dropped", "{}"),
           ("queue_len_max", "{}"), ("waiting_max", "{}"), ("freeze_frames_max", "{}"),
           ("rss_mb_at_warmup", "{:.2f} MiB"), ("rss_growth_mb", "{:.2f} MiB"),
           ("epoch_cpu_last_over_first_median", "{:.3f}"), ("false_alarms", "{}"),
           ("wall_s", "{:.0f} s"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gpsguard_tools.soak", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=60.0, help="drive length (default 60)")
    parser.add_argument("--speed", type=float, default=8.0,
                        help="times real time (default 8; the replay must keep up)")
    parser.add_argument("--seed", type=int, default=60)
    parser.add_argument("--warmup-min", type=float, default=5.0)
    parser.add_argument("--json-out", type=Path, help="write every figure here")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="gpsguard-soak-") as tmp:
        figures = soak(args.minutes, args.speed, args.seed, Path(tmp), warmup_min=args.warmup_min)
    for key, fmt in SUMMARY:
        value = figures[key]
        print(f"{key:34s} {fmt.format(value) if value is not None else '-'}")
    for block in figures["epoch_cpu_blocks"]:
        print(f"  epoch CPU from {block['from_min']:4.0f} min: median {block['median_ms']:.3f} ms,"
              f" p99 {block['p99_ms']:.3f} ms ({block['epochs']} epochs)")
    if args.json_out is not None:
        args.json_out.write_text(json.dumps(figures, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
