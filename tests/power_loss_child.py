"""Child process of tests/test_power_loss.py: the in-process daemon of ``gpsguard demo``,
replaying a drive with a spoofing attack in progress, until it is killed.

It prints ``RECORD <json line>`` after each fault record is durably written (FaultLog.write
returned and the log is healthy) and ``SAVED <n> <mu> <sigma>`` after each adaptive state
save returned True, so the parent knows exactly what had reached the disk at the kill.

    python tests/power_loss_child.py OUT_DIR SPEED SAVE_INTERVAL_S
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Any

from gpsguard.faultlog import FaultLog
from gpsguard.frames import FrameCodec
from gpsguard.runtime.state import AdaptiveState, StateStore
from gpsguard_tools.attacks import AttackSpec
from gpsguard_tools.demo import demo_config_text, run_events
from gpsguard_tools.replay import drive_events
from gpsguard_tools.replay_cli import attacked_track
from gpsguard_tools.synth import synthesize_drive

DRIVE_SEED = 77
DRIVE_MINUTES = 2.5
ATTACK_AFTER_S = 20.0


def _report_writes() -> None:
    real_write, real_save = FaultLog.write, StateStore.save

    def write(self: FaultLog, record: dict[str, Any]) -> None:
        lost = self.lost
        real_write(self, record)
        if self.lost == lost:
            print("RECORD", json.dumps(record, sort_keys=True, default=str), flush=True)

    def save(self: StateStore, state: AdaptiveState) -> bool:
        ok = real_save(self, state)
        if ok:
            print("SAVED", state.n, repr(state.mu_m), repr(state.sigma_m), flush=True)
        return ok

    FaultLog.write = write  # type: ignore[method-assign]
    StateStore.save = save  # type: ignore[method-assign]


def main(out: Path, speed: float, save_interval_s: float) -> None:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    _report_writes()
    drive = synthesize_drive(DRIVE_SEED, DRIVE_MINUTES)
    onset = float(drive.speed_t_s[0]) + ATTACK_AFTER_S
    # the GPS track turns 25° off the real one and stays off: records all the way
    spec = AttackSpec("turn-by-turn", onset, ramp_s=1.0, hold_s=DRIVE_MINUTES * 60.0,
                      magnitude=25.0)
    track = attacked_track(drive, [spec], 10.0)
    events = list(drive_events(drive, track, FrameCodec()))

    def config_text(channel: str, port: str, folder: Path) -> str:
        return demo_config_text(folder, channel, port) + f"save_interval_s = {save_interval_s}\n"

    print("START", flush=True)
    run_events(out, speed, config_text, events, [spec], announce=False)
    print("DONE", flush=True)


if __name__ == "__main__":
    main(Path(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]))
