"""``gpsguard demo``: the daemon in-process on a virtual CAN bus and a pty GPS, fed by a
replay of a built-in synthetic drive with a scripted sequence of the four attacks.

Everything runs on one ScaledClock (faster than real time): the replayer stamps its frames
with it and the daemon reads it, so the daemon sees exactly what it would see live.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
import tty
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from gpsguard.config import load_config
from gpsguard.core.detector import AttackType
from gpsguard.frames import FrameCodec
from gpsguard.runtime.assemble import build_daemon, input_decoder
from gpsguard.runtime.clock import ScaledClock
from gpsguard_tools import attacks
from gpsguard_tools.drive import Drive
from gpsguard_tools.evaluate import attack_track
from gpsguard_tools.prepare import prepare_drive
from gpsguard_tools.replay import MAX_LATE_S, Event, Replayer, drive_events
from gpsguard_tools.replay_cli import attacked_track
from gpsguard_tools.synth import synthesize_drive

DEMO_SEED = 424_242
DEMO_MINUTES = 10.0
SCRIPT = ("turn-by-turn", "overshoot", "stop", "small-bias")
EXPECTED = {"turn-by-turn": AttackType.TURN_BY_TURN, "overshoot": AttackType.OVERSHOOT,
            "stop": AttackType.STOP, "small-bias": AttackType.SMALL_BIAS}
CLEAN_LEAD_S = 90.0
GAP_S = 20.0
MATCH_AFTER_END_S = 2.0
DEMO_GPS_RATE_HZ = 10.0
"""The built-in drives are hdd-like, fixes at 100 Hz: replayed as a 10 Hz receiver's."""

log = logging.getLogger("gpsguard.demo")


@dataclass(frozen=True)
class Outcome:
    type: str
    onset_s: float
    detected_s: float | None
    delay_s: float | None
    type_correct: bool
    detected_as: str | None


def script_attacks(drive: Drive, seed: int = 0) -> list[attacks.AttackSpec]:
    """The four attacks in order, each at the first eligible onset after the previous one."""
    track = attack_track(prepare_drive(drive))
    specs = []
    not_before = track.epoch_t_s[0] + CLEAN_LEAD_S
    rng = np.random.default_rng(seed)
    for kind in SCRIPT:
        for window_s in (60.0, 120.0, 600.0):
            keep = (track.epoch_t_s >= not_before) & (track.epoch_t_s <= not_before + window_s)
            part = attacks.Track(track.epoch_t_s[keep], track.speed_mps[keep],
                                 track.course_rad[keep], track.epoch_s)
            spec = attacks.draw_attack(kind, _no_margins(part), rng) if part.epoch_t_s.size else None
            if spec is not None and spec.end_s < track.epoch_t_s[-1] - 10.0:
                break
        if spec is None:
            raise RuntimeError(f"the demo drive has no room for a {kind} attack")
        specs.append(spec)
        not_before = spec.end_s + GAP_S
    return specs


def _no_margins(track: attacks.Track) -> attacks.Track:
    # the demo places attacks itself; pad the window so draw_attack's lead-in/out fit
    pad_in = np.arange(-attacks.LEAD_IN_S, 0.0, track.epoch_s) + track.epoch_t_s[0]
    pad_out = np.arange(track.epoch_s, attacks.LEAD_OUT_S + 40.0, track.epoch_s) + track.epoch_t_s[-1]
    nan_in, nan_out = np.full(pad_in.size, np.nan), np.full(pad_out.size, np.nan)
    return attacks.Track(np.concatenate([pad_in, track.epoch_t_s, pad_out]),
                         np.concatenate([nan_in, track.speed_mps, nan_out]),
                         np.concatenate([np.full(pad_in.size, track.course_rad[0]), track.course_rad,
                                         np.full(pad_out.size, track.course_rad[-1])]),
                         track.epoch_s)


def demo_config_text(out: Path, channel: str, pty_path: str) -> str:
    return f"""# written by gpsguard demo
[can]
interface = "virtual"
channel = "{channel}"

[gps]
port = "{pty_path}"

[log]
dir = "{out / 'faults'}"
freeze_frame_s = 10

[state]
dir = "{out / 'state'}"
"""


class AlertCapture(can.Listener):
    """An independent listener on the bus: records our ALERT and STATUS frames."""

    def __init__(self, codec: FrameCodec, clock: ScaledClock) -> None:
        self.codec = codec
        self.clock = clock
        self.alerts: list[tuple[float, dict[str, Any]]] = []
        self.status: list[tuple[float, dict[str, Any]]] = []

    def on_message_received(self, msg: can.Message) -> None:
        # stamped on the demo's clock: the virtual bus stamps frames with the wall clock
        if msg.arbitration_id == self.codec.alert_id:
            self.alerts.append((self.clock.monotonic(), self.codec.decode(msg)))
        elif msg.arbitration_id == self.codec.status_id:
            self.status.append((self.clock.monotonic(), self.codec.decode(msg)))

    @property
    def status_frames(self) -> int:
        return len(self.status)

    @property
    def alert_frames(self) -> int:
        return len(self.alerts)

    def onsets(self) -> list[tuple[float, int]]:
        """(time, attack type) of every rising edge of ACTIVE, with the type the alert
        settles on within its first ``TYPE_SETTLE_S`` (an alarm the consistency horizons
        raise is re-typed once the per-epoch checks see the attack's shape)."""
        out: list[tuple[float, int]] = []
        active = False
        for t, sig in self.alerts:
            if sig["ACTIVE"] and not active:
                out.append((t, int(sig["ATTACK_TYPE"])))
            elif sig["ACTIVE"] and t <= out[-1][0] + TYPE_SETTLE_S:
                out[-1] = (out[-1][0], int(sig["ATTACK_TYPE"]))
            active = bool(sig["ACTIVE"])
        return out


TYPE_SETTLE_S = 1.0


def score(specs: list[attacks.AttackSpec], onsets: list[tuple[float, int]],
          start_s: float) -> tuple[list[Outcome], int]:
    """Match alert onsets to the injected attacks; the rest are false alarms."""
    used: set[int] = set()
    outcomes = []
    for spec in specs:
        end = _attack_end(spec)
        hit = next((i for i, (t, _) in enumerate(onsets)
                    if i not in used and spec.onset_s <= t <= end + MATCH_AFTER_END_S), None)
        if hit is None:
            outcomes.append(Outcome(spec.kind, round(spec.onset_s - start_s, 3), None, None, False,
                                    None))
            continue
        used.add(hit)
        t, kind = onsets[hit]
        outcomes.append(Outcome(spec.kind, round(spec.onset_s - start_s, 3), round(t - start_s, 3),
                                round(t - spec.onset_s, 3), AttackType(kind) is EXPECTED[spec.kind],
                                AttackType(kind).label))
    # a second onset inside an attack's window (the alarm cleared while the car stood, then
    # the snap-back flagged again) belongs to that attack; anything else is a false alarm
    inside = {i for i, (t, _) in enumerate(onsets)
              if any(s.onset_s <= t <= _attack_end(s) + MATCH_AFTER_END_S for s in specs)}
    return outcomes, len(onsets) - len(used | inside)


def _attack_end(spec: attacks.AttackSpec) -> float:
    return spec.end_s


@dataclass
class ScenarioResult:
    outcomes: list[Outcome]
    false_alarms: int
    capture: AlertCapture
    start_s: float
    facts: dict[str, Any]


def run_scenario(out: Path, speed: float, drive: Drive, specs: list[attacks.AttackSpec],
                 nmea_filter: Callable[[float, bytes], bytes | None] | None = None,
                 announce: bool = True,
                 device_gone: Sequence[tuple[float, float]] = (),
                 gps_rate_hz: float | None = DEMO_GPS_RATE_HZ) -> ScenarioResult:
    """Replay ``drive`` with ``specs`` into an in-process daemon; score its alerts.

    ``nmea_filter(t_rel_s, data)`` may rewrite or drop (None) each NMEA epoch — a GPS outage.
    ``device_gone``: (from, to) drive seconds during which the GPS device does not exist.
    ``gps_rate_hz``: the fixes resampled onto this rate; None: every fix at its recorded time
    (a 1 Hz or a recorded drive). ``facts["gps_fixes"]`` says what became of them.
    """
    track = attacked_track(drive, specs, gps_rate_hz)
    codec = FrameCodec()
    events = list(drive_events(drive, track, codec))
    result = run_events(out, speed, lambda channel, port, d: demo_config_text(d, channel, port),
                        events, specs, nmea_filter, announce, device_gone=device_gone)
    result.facts["gps_fixes"] = dataclasses.asdict(track.counts) if track.counts else None
    return result


ConfigText = Callable[[str, str, Path], str]
"""(virtual channel, pty path, output folder) → the daemon's config file text."""


class PtyGps:
    """A GPS receiver on a pty, reached through a symlink the way udev names one (/dev/gps0).

    ``unplug`` closes the pty and removes the link (the device is gone); ``plug`` creates a
    new pty and points the link at it. ``unplug(cut_bytes)`` first writes the start of a
    sentence, and the next ``write`` after ``plug`` starts in the middle of one: the cable
    was pulled, and put back, mid-sentence.
    """

    def __init__(self, link: Path) -> None:
        self.link = link
        self._fds: tuple[int, int] | None = None
        self._cut_next = False
        self.plug()

    @property
    def present(self) -> bool:
        return self._fds is not None

    def plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        tmp = self.link.with_name(self.link.name + ".new")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.link)
        self._fds = (master, slave)

    def unplug(self, cut_bytes: bytes = b"", taken: Callable[[], bool] = lambda: True) -> None:
        """Remove the device; ``taken()`` tells when the reader has ``cut_bytes`` (a pty drops
        what is unread on close, so the cut would not happen under the reader)."""
        if self._fds is None:
            return
        if cut_bytes:
            os.write(self._fds[0], cut_bytes)
            self._cut_next = True
            done, deadline = threading.Event(), time.monotonic() + 5.0
            while not taken() and time.monotonic() < deadline:
                done.wait(0.002)
        self.link.unlink(missing_ok=True)
        for fd in self._fds:
            os.close(fd)
        self._fds = None

    def write(self, data: bytes) -> None:
        if self._fds is None:
            return
        if self._cut_next:
            self._cut_next = False
            data = data[data.find(b",", data.find(b",") + 1):]  # from inside the first sentence
        os.write(self._fds[0], data)

    def close(self) -> None:
        self.unplug()


def run_events(out: Path, speed: float, config_text: ConfigText, events: Iterable[Event],
               specs: list[attacks.AttackSpec],
               nmea_filter: Callable[[float, bytes], bytes | None] | None = None,
               announce: bool = True,
               make_capture: Callable[[FrameCodec, ScaledClock], AlertCapture] = AlertCapture,
               device_gone: Sequence[tuple[float, float]] = (),
               socketcan: str | None = None,
               max_late_s: float | None = None,
               wrap_sender: Callable[[can.BusABC], can.BusABC] | None = None) -> ScenarioResult:
    """Replay ``events`` (CAN frames and NMEA epochs, in time order; an iterator is consumed
    lazily) into an in-process daemon. ``make_capture`` builds the listener on the bus (the
    default ``AlertCapture`` keeps every frame). ``device_gone``: (from, to) drive seconds
    during which the GPS device does not exist. ``socketcan``: a SocketCAN interface (vcan0)
    to replay over instead of a private python-can ``virtual`` channel; ``config_text``
    must then configure the daemon's bus as ``socketcan`` on it. ``max_late_s``: the
    replayer's limit (``replay.Replayer``); None takes ``replay.MAX_LATE_S`` on SocketCAN,
    which stamps frames on arrival, and no limit on the ``virtual`` channel, whose frames
    keep the stamps the replayer gives them. ``wrap_sender``: wraps the replayer's bus."""
    out = out.resolve()
    stream = iter(events)
    first = next(stream)
    last = [first]

    def tracked() -> Iterator[Event]:
        yield first
        for event in stream:
            last[0] = event
            yield event

    out.mkdir(parents=True, exist_ok=True)
    gps = PtyGps(out / "gps0")
    channel = socketcan or f"gpsguard-demo-{os.getpid()}-{threading.get_ident()}"
    config_path = out / "demo.toml"
    config_path.write_text(config_text(channel, str(gps.link), out))
    config = load_config(config_path)
    start_s = first.t_s
    clock = ScaledClock(start_s, speed)
    codec = FrameCodec(None, config.output.alert_id, config.output.status_id)
    if socketcan is None:
        sender = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        listener_bus = can.Bus(interface="virtual", channel=channel)
    else:  # the kernel stamps each frame as it is received
        sender = can.Bus(interface="socketcan", channel=channel)
        listener_bus = can.Bus(interface="socketcan", channel=channel)
    capture = make_capture(codec, clock)
    notifier = can.Notifier(listener_bus, [capture])
    daemon_bus = can.Bus(can_filters=input_decoder(config).filters(), **config.can.bus_kwargs())
    daemon = build_daemon(config, daemon_bus, clock)
    worker = threading.Thread(target=daemon.run, name="gpsguard-daemon")
    worker.start()
    # the receiver is plugged in before the drive starts: opening a serial port flushes what
    # was written to it before, so replaying earlier would lose the first epoch
    deadline = time.monotonic() + 5.0
    while daemon.gps.stats.connects == 0 and time.monotonic() < deadline:
        time.sleep(0.005)
    announced: set[int] = set()

    def progress(_stats: Any, t_rel: float) -> None:
        for i, spec in enumerate(specs):
            if announce and i not in announced and spec.onset_s - start_s <= t_rel:
                announced.add(i)
                print(f"[{t_rel:7.1f} s] injecting {spec.kind}", flush=True)

    def write_gps(data: bytes) -> None:
        t_rel = clock.monotonic() - start_s
        gone = any(a <= t_rel < b for a, b in device_gone)
        if gone and gps.present:
            cut = data[:data.find(b",", data.find(b",") + 1)]
            gps.unplug(cut, lambda: daemon.nmea.buffered_bytes == len(cut))
        elif not gone and not gps.present:
            gps.plug()
        kept = data if nmea_filter is None else nmea_filter(t_rel, data)
        if kept:
            gps.write(kept)

    if max_late_s is None:
        max_late_s = MAX_LATE_S if socketcan is not None else math.inf
    replayer = Replayer(sender if wrap_sender is None else wrap_sender(sender), write_gps,
                        clock, progress, max_late_s)
    stamp = _ClockStamp(clock, start_s)
    logging.getLogger("gpsguard").addFilter(stamp)
    try:
        stats = replayer.run(tracked(), start_s, start_s)
        _wait(clock, 1.5)
    finally:
        logging.getLogger("gpsguard").removeFilter(stamp)
        daemon.stop()
        worker.join(timeout=5.0)
        notifier.stop()
        for bus in (sender, listener_bus, daemon_bus):
            bus.shutdown()
        gps.close()
    outcomes, false_alarms = score(specs, capture.onsets(), start_s)
    facts = {"frames": stats.frames, "epochs": stats.epochs, "status_frames": capture.status_frames,
             "alert_frames": capture.alert_frames, "fault_dir": str(config.log.dir),
             "duration_s": float(last[0].t_s - start_s), "speed": speed,
             "replay_late_s": stats.late_s, "replay_skipped_frames": stats.skipped_frames,
             "replay_gaps": stats.gaps,
             "gps_source": daemon.gps.stats,
             "nmea_epochs": daemon.nmea.stats.epochs,
             "judged_fixes": daemon.pipeline.judged_fixes,
             "auto_profile": None if daemon.profile is None else {
                 "chosen": daemon.profile.choice.as_dict() if daemon.profile.choice else None,
                 "waiting_epochs": daemon.profile.waiting_epochs},
             "nmea_bad": dict(daemon.nmea.stats.bad_by_kind),
             "nmea_garbage_bytes": daemon.nmea.stats.garbage_bytes}
    return ScenarioResult(outcomes, false_alarms, capture, start_s, facts)


def run_demo(out: Path, speed: float) -> ScenarioResult:
    """The demo: the built-in drive with the four scripted attacks."""
    drive = synthesize_drive(DEMO_SEED, DEMO_MINUTES)
    return run_scenario(out, speed, drive, script_attacks(drive))


class _ClockStamp(logging.Filter):
    """Prefixes the daemon's log lines with the drive time they happened at."""

    def __init__(self, clock: ScaledClock, start_s: float) -> None:
        super().__init__()
        self.clock = clock
        self.start_s = start_s

    def filter(self, record: logging.LogRecord) -> bool:
        record.msg = f"[{self.clock.monotonic() - self.start_s:7.1f} s] {record.msg}"
        return True


def _wait(clock: ScaledClock, seconds: float) -> None:
    done = threading.Event()
    done.wait(seconds / clock.rate)
