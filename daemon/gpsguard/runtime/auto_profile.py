"""``detector.profile = "auto"`` in the daemon: every bundled profile's detector, held until the
receiver has chosen one (``receiver_profile.ProfileChooser``), then that one for the run.

Until the choice no epoch is judged: they are counted (``waiting_epochs``) and said in the
decision's log line. The choice is made once and kept (no switching back and forth).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from gpsguard.core.monitor import Monitor
from gpsguard.core.predictor import MlpPredictor
from gpsguard.frames import DaemonState
from gpsguard.nmea import GpsEpoch
from gpsguard.receiver_profile import ProfileChoice, ProfileChooser

log = logging.getLogger("gpsguard")


@dataclass(frozen=True)
class DetectorParts:
    """One profile's detector, ready to run: its model, monitor and calibration file."""

    profile: str
    model: MlpPredictor
    monitor: Monitor
    calibration_path: Path
    calibration_sha256: str


class AutoProfile:
    """The profiles to choose from, the chooser, and what to do with the choice (``use``)."""

    def __init__(self, parts: dict[str, DetectorParts], use: Callable[[DetectorParts], None],
                 chooser: ProfileChooser | None = None) -> None:
        self.parts = parts
        self.use = use
        self.chooser = chooser if chooser is not None else ProfileChooser()
        self.waiting_epochs = 0
        """Epochs that came before the choice, not judged."""

    @property
    def choice(self) -> ProfileChoice | None:
        return self.chooser.choice

    @property
    def pending(self) -> bool:
        return self.chooser.choice is None

    def observe(self, epoch: GpsEpoch) -> ProfileChoice | None:
        """Take one epoch while the choice is pending; the choice when this epoch makes it
        (its profile is then in use, and this epoch is the first one judged)."""
        choice = self.chooser.observe(epoch)
        if choice is None:
            self.waiting_epochs += 1
            return None
        self.use(self.parts[choice.profile])
        log.info("receiver profile %s (auto) chosen from %d fixes by %s: %s; %d epochs before "
                 "it were not judged", choice.profile, choice.fixes, choice.rule, choice.reason,
                 self.waiting_epochs)
        return choice

    def shown(self, state: DaemonState) -> tuple[DaemonState, str | None]:
        """What STATUS shows for the tracker's ``state``: ``starting`` while fixes come and
        none is judged yet, and the profile (``status_note``)."""
        if self.pending and state is DaemonState.OK:
            state = DaemonState.STARTING
        return state, self.status_note()

    def status_note(self) -> str | None:
        """What STATUS adds to its state: the profile, or that it is being chosen from fixes
        (None before the first fix)."""
        choice = self.chooser.choice
        if choice is None and self.chooser.fixes == 0:
            return None
        if choice is None:
            return f"choosing the receiver profile (auto, {self.chooser.fixes} fixes so far)"
        return f"profile {choice.profile} (auto)"
