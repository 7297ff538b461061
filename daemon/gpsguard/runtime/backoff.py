"""Capped exponential backoff between attempts to reopen a lost input (GPS link, CAN bus)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Backoff:
    """Seconds to wait before retry ``attempt`` (0 = the first after a failure): ``first_s``
    multiplied by ``factor`` per attempt, never more than ``max_s``."""

    first_s: float
    max_s: float
    factor: float = 2.0

    def delay_s(self, attempt: int) -> float:
        return float(min(self.max_s, self.first_s * self.factor ** min(max(attempt, 0), 64)))
