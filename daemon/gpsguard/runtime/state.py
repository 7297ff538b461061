"""The adaptive detector's learnt state (n, μ, σ), kept across restarts.

Saved at a bounded interval and at shutdown by write-to-temp, fsync, rename, fsync of the
folder — a power cut leaves the old file or the new one, never half of one. Restored at
start so a restart neither forgets what was learnt nor lets an attacker reset it by
power-cycling the gateway. A file for another model or calibration, or one that does not
validate, is ignored (and said so): the calibration's n0, μ0, σ0 apply then.
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gpsguard.faultlog import FILE_MODE, make_dir, write_all

log = logging.getLogger("gpsguard.state")
STATE_FORMAT = "gpsguard-adaptive-state-1"
FILE_NAME = "adaptive_state.json"


@dataclass(frozen=True)
class AdaptiveState:
    n: int
    mu_m: float
    sigma_m: float


class StateStore:
    def __init__(self, directory: Path, identity: dict[str, Any]) -> None:
        self.path = Path(directory) / FILE_NAME
        self.identity = identity
        self.failures = 0

    def load(self) -> AdaptiveState | None:
        try:
            doc = json.loads(self.path.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:  # ValueError: bad JSON or not UTF-8
            log.warning("ignoring %s: unreadable (%s)", self.path, exc)
            return None
        problem = _problem(doc, self.identity)
        if problem:
            log.warning("ignoring %s: %s", self.path, problem)
            return None
        return AdaptiveState(int(doc["n"]), float(doc["mu_m"]), float(doc["sigma_m"]))

    def save(self, state: AdaptiveState) -> bool:
        """Write atomically; False (logged once per failure streak) when the disk refuses."""
        doc = {"format": STATE_FORMAT, "n": state.n, "mu_m": state.mu_m,
               "sigma_m": state.sigma_m, **self.identity}
        tmp = self.path.with_suffix(".tmp")
        try:
            make_dir(self.path.parent)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, FILE_MODE)
            try:
                os.fchmod(fd, FILE_MODE)  # whatever the umask
                write_all(fd, (json.dumps(doc, sort_keys=True) + "\n").encode())
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
            dir_fd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)
        except OSError as exc:
            if self.failures == 0:
                log.error("cannot save the adaptive state to %s: %s", self.path, exc)
            self.failures += 1
            return False
        self.failures = 0
        return True


def _problem(doc: Any, identity: dict[str, Any]) -> str | None:
    if not isinstance(doc, dict) or doc.get("format") != STATE_FORMAT:
        return f"'format' is not {STATE_FORMAT!r}"
    for key, value in identity.items():
        if doc.get(key) != value:
            return f"it belongs to another {key} ({doc.get(key)!r})"
    n, mu, sigma = doc.get("n"), doc.get("mu_m"), doc.get("sigma_m")
    if not isinstance(n, int) or isinstance(n, bool) or n < 2:
        return "'n' must be an integer ≥ 2"
    for key, value in (("mu_m", mu), ("sigma_m", sigma)):
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            return f"'{key}' must be a finite number"
    if sigma <= 0:  # type: ignore[operator]
        return "'sigma_m' must be positive"
    return None
