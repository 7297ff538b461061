"""Bad input and the CAN controller's state, as the daemon logs them: each kind once.

Bad NMEA sentences and dropped CAN frames are counted by their readers (STATUS BAD_NMEA /
BAD_CAN); the first of each kind is logged with an example, the rest only counted. The CAN
controller's state, from error frames, is logged on each change.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from gpsguard.nmea import NmeaStats
from gpsguard.runtime.can_input import CanDecoder
from gpsguard.runtime.can_link import controller_errors

log = logging.getLogger("gpsguard")


@dataclass
class Counters:
    """What went wrong, by name (``can_errors``, ``gps_link_lost``, ``send_errors``, …)."""

    extra: dict[str, int] = field(default_factory=dict)

    def count(self, name: str) -> None:
        self.extra[name] = self.extra.get(name, 0) + 1


class InputReport:
    """Logs the first example of each kind of bad input, and controller state changes;
    ``count(name)`` counts each error frame's kind."""

    def __init__(self, nmea: NmeaStats, decoder: CanDecoder, count: Callable[[str], None]) -> None:
        self.nmea = nmea
        self.decoder = decoder
        self.count = count
        self.controller = "error-active"
        self._logged: set[str] = set()

    def log_new_kinds(self) -> None:
        """Log the first bad NMEA sentence and the first dropped CAN frame of each kind, once.
        %r keeps the text on one line."""
        if len(self.nmea.examples) + len(self.decoder.examples) <= len(self._logged):
            return
        for source, examples in (("NMEA sentence", self.nmea.examples),
                                 ("CAN frame", self.decoder.examples)):
            for kind, example in examples.items():
                if f"{source}:{kind}" not in self._logged:
                    self._logged.add(f"{source}:{kind}")
                    log.warning("bad %s (%s), dropped; further ones are only counted: %r",
                                source, kind, example)

    def on_error_frame(self, msg: can.Message) -> None:
        """Controller state from an error frame: counted, logged on each change of state."""
        for kind in controller_errors(msg):
            self.count(f"can_{kind}".replace("-", "_"))
            state = "error-active" if kind == "restarted" else kind
            if state == self.controller:
                continue
            self.controller = state
            if state == "bus-off":
                log.error("CAN controller bus-off: no frames until it restarts (restart-ms)")
            elif state == "error-passive":
                log.warning("CAN controller error-passive")
            else:
                log.warning("CAN controller error-active again (%s)", kind)
