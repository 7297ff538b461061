"""``kill -9`` at random moments: the fault log and the adaptive state survive whole.

A SIGKILL stops a process between any two instructions, like a power cut does to the
daemon (minus the page cache, which the fsyncs cover). The daemon runs in a child process
(tests/power_loss_child.py) with a spoofing attack in progress, so fault records are being
written, and the adaptive state is saved every 0.2 s of drive time, so kills land during
saves too. After each kill the log and the state file are checked against what the child
had reported as durably written, and the next run must restore the state.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from gpsguard.faultlog import read_log
from gpsguard.runtime.state import AdaptiveState, StateStore

CHILD = Path(__file__).resolve().parent / "power_loss_child.py"
SPEED = 5.0
SAVE_INTERVAL_S = 0.2
KILLS = 4
SEED = 20261214


class Child:
    """One run of the child, its stdout read on a thread (RECORD / SAVED lines)."""

    def __init__(self, out: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, str(CHILD), str(out), str(SPEED),
                                      str(SAVE_INTERVAL_S)], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.records: list[dict[str, object]] = []
        self.saved: list[AdaptiveState] = []
        self.started = threading.Event()
        self.stderr = ""
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            kind, _, rest = line.rstrip("\n").partition(" ")
            if kind == "RECORD":
                self.records.append(json.loads(rest))
            elif kind == "SAVED":
                n, mu, sigma = rest.split()
                self.saved.append(AdaptiveState(int(n), float(mu), float(sigma)))
            elif kind == "START":
                self.started.set()

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=30.0)
        self._reader.join(timeout=30.0)
        assert self.proc.stderr is not None
        self.stderr = self.proc.stderr.read()


    def wait_for_records(self, count: int, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while len(self.records) < count:
            assert self.proc.poll() is None, "the child died"
            assert time.monotonic() < deadline, "the child never wrote a fault record"
            time.sleep(0.05)


def state_identity() -> dict[str, object]:
    """What the daemon's bundled model and calibration stamp on their state file."""
    from gpsguard.artifacts import bundled_path, load_model
    from gpsguard.faultlog import file_identity

    return {"model_identity": load_model(bundled_path("model.npz")).identity,
            "calibration_sha256": file_identity(bundled_path("calibration.json"))["sha256"],
            "mode": "gpsguard"}


@pytest.mark.slow
def test_kill_9_mid_attack_loses_no_written_record_and_never_tears_the_state(tmp_path: Path) -> None:
    rng = random.Random(SEED)
    out = tmp_path / "run"
    log_dir, state_dir = out / "faults", out / "state"
    previous: AdaptiveState | None = None
    for run in range(KILLS):
        before = read_log(log_dir).records if log_dir.exists() else []
        child = Child(out)
        try:
            assert child.started.wait(60.0), "the child did not start"
            # a kill while records are being written: after the onset, at a random moment
            child.wait_for_records(5, 120.0)
            time.sleep(rng.uniform(0.0, 3.0))
        finally:
            child.kill()
        contents = read_log(log_dir)
        assert contents.unreadable == 0, f"run {run}: a torn line"
        written = contents.records[len(before):]
        assert contents.records[:len(before)] == before, f"run {run}: an earlier record changed"
        # every record reported as written is there, in order; at most the one in flight more
        assert written[:len(child.records)] == child.records, f"run {run}"
        assert len(written) - len(child.records) in (0, 1), f"run {run}"
        assert len(child.records) >= 5
        for path in (log_dir / "freeze").glob("*.log"):
            list(can.LogReader(str(path)))  # complete: an atomic rename, never half a file
        # the state file is whole: the last save reported, or the one after it
        state = StateStore(state_dir, state_identity()).load()
        assert state is not None, f"run {run}: the state file does not load"
        assert child.saved, f"run {run}: no state was saved"
        last = child.saved[-1]
        assert state == last or state.n > last.n, (state, last)
        if previous is not None:  # this run started from what the last one left
            assert f"adaptive state restored: n {previous.n}," in child.stderr, child.stderr[-2000:]
            assert child.saved[0].n >= previous.n
        previous = state
        print(f"run {run}: {len(written)} records after the kill, {len(child.records)} reported "
              f"written, {len(child.saved)} state saves, state n {state.n}")


CHILD_SAVES = """
import sys
from pathlib import Path
from gpsguard.runtime.state import AdaptiveState, StateStore
store = StateStore(Path(sys.argv[1]), {"model_identity": "m", "calibration_sha256": "c", "mode": "gpsguard"})
n = 2
store.save(AdaptiveState(n, 1.0, 1.0))
print("GO", flush=True)
while True:
    n += 1
    store.save(AdaptiveState(n, float(n), 1.0 + n / 1e6))
"""


def test_kill_9_in_a_loop_of_state_saves_leaves_the_old_or_the_new_file(tmp_path: Path) -> None:
    rng = random.Random(SEED)
    identity = {"model_identity": "m", "calibration_sha256": "c", "mode": "gpsguard"}
    store = StateStore(tmp_path, identity)
    torn_tmp = 0
    last_n = 0
    for _ in range(20):
        proc = subprocess.Popen([sys.executable, "-c", CHILD_SAVES, str(tmp_path)],
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout is not None and proc.stdout.readline() == "GO\n"
        time.sleep(rng.uniform(0.0, 0.2))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30.0)
        proc.stdout.close()
        torn_tmp += (tmp_path / "adaptive_state.tmp").exists()
        state = store.load()
        assert state is not None
        # one save's values, never a mix of two: mu and sigma were written with this n
        assert state == AdaptiveState(state.n, float(state.n), 1.0 + state.n / 1e6) or state.n == 2
        assert state.n >= 2
        last_n = max(last_n, state.n)
    print(f"{torn_tmp} of 20 kills left a temporary file (landed inside a save), last n {last_n}")
    # the kills did land inside saves (a temporary file was left behind), not only between
    assert torn_tmp >= 1
    assert last_n > 2
    # nothing else is ever left in the folder; the next save overwrites the temporary file
    assert set(os.listdir(tmp_path)) <= {"adaptive_state.json", "adaptive_state.tmp"}
