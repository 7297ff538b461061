"""Streaming NMEA 0183 reader: raw serial bytes in, one merged GPS epoch per receiver fix out.

Three steps, one module each: ``framing`` cuts the bytes into sentences, ``sentences``
parses one sentence into what it says, ``epochs`` merges a fix's sentences into a
``GpsEpoch`` (``NmeaReader``). The rules are written out in docs/gps-input.md. Writing
NMEA is for the tools only: ``gpsguard_tools.nmea_writer``.
"""

from gpsguard.nmea.epochs import (
    MAX_PARTS_PER_EPOCH,
    MAX_SENTENCE_NAMES,
    OTHER_SENTENCES,
    RATE_WINDOW,
    SECONDS_PER_DAY,
    GpsEpoch,
    NmeaConfig,
    NmeaReader,
    NmeaStats,
)
from gpsguard.nmea.sentences import BAD_KINDS, KNOT_MPS, MAX_SPEED_MPS, TALKERS, USED_TYPES

__all__ = ["BAD_KINDS", "KNOT_MPS", "MAX_PARTS_PER_EPOCH", "MAX_SENTENCE_NAMES", "MAX_SPEED_MPS",
           "OTHER_SENTENCES", "RATE_WINDOW", "SECONDS_PER_DAY", "TALKERS", "USED_TYPES", "GpsEpoch",
           "NmeaConfig", "NmeaReader", "NmeaStats"]
