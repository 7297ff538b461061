"""gpsguard's CAN frames: alert and status out, generic speed and yaw rate in.

cantools packs every frame from the DBC (``dbc/gpsguard.dbc``, bundled as package data);
this module only saturates the values, keeps the rolling counters and computes the CRC.

Protection of GPSGUARD_ALERT and GPSGUARD_STATUS, in the style of AUTOSAR E2E profile 1
(CRC in byte 0, counter in the low nibble of byte 1), simplified: the CRC is
:func:`crc8_j1850` over the arbitration id's low byte, its high byte, then frame bytes
1..7, so a frame copied onto another id fails the check. The counter counts 0..15 and
wraps, one counter per frame. See ``docs/can-frames.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import can
import cantools
from cantools.database.can import Database, Signal
from cantools.database.can import Message as DbcMessage

from gpsguard.artifacts import bundled_path
from gpsguard.core.alarm import AlarmState
from gpsguard.core.detector import AttackType
from gpsguard.errors import BadInputError

ALERT = "GPSGUARD_ALERT"
STATUS = "GPSGUARD_STATUS"
SPEED = "GPSGUARD_SPEED"
YAW_RATE = "GPSGUARD_YAW_RATE"
PROTECTED = (ALERT, STATUS)
COUNTER_MODULUS = 16
FRAME_LENGTH = 8
MAX_STANDARD_ID = 0x7FF

CRC8_J1850_POLY = 0x1D
CRC8_J1850_INIT = 0xFF
CRC8_J1850_XOR_OUT = 0xFF

SignalValues = dict[str, float | int | bool]

ALARM_STATE_CODES = {AlarmState.CALM: 0, AlarmState.PENDING: 1, AlarmState.RAISED: 2,
                     AlarmState.CLEARING: 3, AlarmState.UNVERIFIED: 4}
"""The alarm's states as ALERT and STATUS send them (``ALARM_STATE``)."""
LATCHED_STATES = (AlarmState.RAISED, AlarmState.CLEARING)
"""The states STATUS.ALARM_LATCHED is 1 in."""


class DaemonState(IntEnum):
    """Daemon states; the values are the ones sent in GPSGUARD_STATUS.STATE."""

    STARTING = 0
    OK = 1
    GPS_UNAVAILABLE = 2
    CAN_STALE = 3
    SPOOFING = 4

    @property
    def label(self) -> str:
        return self.name.lower()


class FrameDefinitionError(BadInputError):
    """The DBC cannot be read or does not describe the frames gpsguard needs."""


class FrameError(ValueError):
    """A received frame is not one of ours or cannot be decoded."""


def crc8_j1850(data: bytes | bytearray) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, final XOR 0xFF, not reflected.

    The check value (CRC of ``b"123456789"``) is 0x4B.
    """
    crc = CRC8_J1850_INIT
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_J1850_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ CRC8_J1850_XOR_OUT


def frame_crc(arbitration_id: int, data: bytes | bytearray) -> int:
    """The CRC byte of a protected frame: over id low byte, id high byte, ``data[1:8]``."""
    id_bytes = bytes((arbitration_id & 0xFF, (arbitration_id >> 8) & 0xFF))
    return crc8_j1850(id_bytes + bytes(data[1:FRAME_LENGTH]))


@dataclass(frozen=True)
class CounterResult:
    """What one received counter says about the frames before it."""

    lost: int
    """Frames missing between the previous counter and this one (0 when in sequence)."""
    repeated: bool
    """The counter equals the previous one: the same frame again, or a stuck sender."""

    @property
    def ok(self) -> bool:
        return self.lost == 0 and not self.repeated


class CounterChecker:
    """Follows one frame's rolling counter (0..15) and reports lost and repeated frames.

    Feed it the COUNTER of each frame whose CRC checked out, one checker per frame id.
    16 or more frames lost in a row look like none lost (the counter aliases); a consumer
    also needs a timeout on the frame's cycle time, and calls :meth:`reset` after one.
    """

    def __init__(self, modulus: int = COUNTER_MODULUS) -> None:
        self.modulus = modulus
        self.lost_total = 0
        self.repeated_total = 0
        self._last: int | None = None

    def check(self, counter: int) -> CounterResult:
        """Judge ``counter`` against the previous one; the first after a reset is in sequence."""
        if not 0 <= counter < self.modulus:
            raise ValueError(f"counter {counter} outside 0..{self.modulus - 1}")
        last, self._last = self._last, counter
        if last is None:
            return CounterResult(lost=0, repeated=False)
        step = (counter - last) % self.modulus
        result = CounterResult(lost=max(step - 1, 0), repeated=step == 0)
        self.lost_total += result.lost
        self.repeated_total += int(result.repeated)
        return result

    def reset(self) -> None:
        """Forget the previous counter (after a timeout or a sender restart)."""
        self._last = None


class FrameCodec:
    """Builds and decodes gpsguard's frames with cantools; owns the rolling counters.

    ``dbc_path`` defaults to the bundled DBC. ``alert_id`` and ``status_id`` re-target
    GPSGUARD_ALERT and GPSGUARD_STATUS to other 11-bit ids (the CRC follows the id).
    Values outside a signal's range (±inf included) are saturated to its limits before
    encoding, so an out-of-range value never raises; NaN is refused with ValueError.
    """

    def __init__(self, dbc_path: Path | None = None, alert_id: int | None = None,
                 status_id: int | None = None) -> None:
        path = dbc_path if dbc_path is not None else bundled_path("gpsguard.dbc")
        self._db = _load_database(path)
        _retarget(self._db, {ALERT: alert_id, STATUS: status_id}, path)
        self._counters = dict.fromkeys(PROTECTED, 0)

    @property
    def alert_id(self) -> int:
        return int(self._db.get_message_by_name(ALERT).frame_id)

    @property
    def status_id(self) -> int:
        return int(self._db.get_message_by_name(STATUS).frame_id)

    def alert(self, attack: AttackType, displacement_error_m: float, speed_error_mps: float,
              epsilon_m: float, score: float, active: bool,
              alarm_state: AlarmState) -> can.Message:
        """GPSGUARD_ALERT: errors and ε in m (speed error in m/s), score dimensionless;
        ``alarm_state`` after the last judged fix."""
        return self._protected(ALERT, {
            "ALARM_STATE": ALARM_STATE_CODES[alarm_state],
            "ATTACK_TYPE": int(attack),
            "DISPLACEMENT_ERROR": displacement_error_m,
            "SPEED_ERROR": speed_error_mps,
            "EPSILON": epsilon_m,
            "SCORE": score,
            "ACTIVE": int(active),
        })

    def status(self, state: DaemonState, bad_nmea: int, bad_can: int, dropped: int,
               gps_fix: bool, alarm_state: AlarmState, log_lost: int = 0,
               receiver_noisy: bool = False) -> can.Message:
        """GPSGUARD_STATUS: the counts since start saturate at their field's maximum;
        ``ALARM_LATCHED`` follows ``alarm_state``; ``receiver_noisy``: the receiver is
        noisier than its profile (``receiver_watch``)."""
        return self._protected(STATUS, {
            "STATE": int(state),
            "BAD_NMEA": bad_nmea,
            "BAD_CAN": bad_can,
            "DROPPED": dropped,
            "GPS_FIX": int(gps_fix),
            "ALARM_LATCHED": int(alarm_state in LATCHED_STATES),
            "ALARM_STATE": ALARM_STATE_CODES[alarm_state],
            "RECEIVER_NOISY": int(receiver_noisy),
            "LOG_LOST": log_lost,
        })

    def speed_frame(self, speed_kmh: float) -> can.Message:
        """GPSGUARD_SPEED: vehicle speed in km/h (0..655.35, unsigned)."""
        return self._unprotected(SPEED, {"SPEED": speed_kmh})

    def yaw_rate_frame(self, yaw_rate_dps_left: float) -> can.Message:
        """GPSGUARD_YAW_RATE: yaw rate in deg/s, positive = left (counter-clockwise).

        Recordings with clockwise-positive yaw rate (``yaw_rate_dps_cw``) are negated first.
        """
        return self._unprotected(YAW_RATE, {"YAW_RATE": yaw_rate_dps_left})

    def decode(self, msg: can.Message) -> SignalValues:
        """The physical signal values of one of our frames, enums as plain integers.

        Protected frames (alert, status) also get ``"crc_ok"``; a consumer uses nothing
        else of a frame whose ``crc_ok`` is False. Raises :class:`FrameError` for frames
        that are not ours or have the wrong length.
        """
        message = self._message_for(msg)
        data = bytes(msg.data)
        if len(data) != message.length:
            raise FrameError(f"{message.name}: {len(data)} data bytes, expected {message.length}")
        decoded = message.decode(data, decode_choices=False)
        if not isinstance(decoded, dict):
            raise FrameError(f"{message.name}: not a plain frame")
        values: SignalValues = {name: _number(value) for name, value in decoded.items()}
        if message.name in PROTECTED:
            values["crc_ok"] = values["CRC"] == frame_crc(msg.arbitration_id, data)
        return values

    def _message_for(self, msg: can.Message) -> DbcMessage:
        if msg.is_extended_id or msg.is_fd or msg.is_remote_frame:
            raise FrameError(f"id 0x{msg.arbitration_id:X}: not a classic standard data frame")
        try:
            return self._db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            raise FrameError(f"id 0x{msg.arbitration_id:03X}: not a gpsguard frame") from None

    def _protected(self, name: str, values: Mapping[str, float]) -> can.Message:
        message = self._db.get_message_by_name(name)
        counter = self._counters[name]
        self._counters[name] = (counter + 1) % COUNTER_MODULUS
        signals = _saturated(message, {**values, "COUNTER": counter, "CRC": 0})
        signals["CRC"] = frame_crc(message.frame_id, message.encode(signals))
        return _can_message(message, message.encode(signals))

    def _unprotected(self, name: str, values: Mapping[str, float]) -> can.Message:
        message = self._db.get_message_by_name(name)
        return _can_message(message, message.encode(_saturated(message, values)))


def _load_database(path: Path) -> Database:
    try:
        db = cantools.database.load_file(str(path), strict=True)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        raise FrameDefinitionError(f"{path}: cannot load DBC: {exc}") from exc
    if not isinstance(db, Database):
        raise FrameDefinitionError(f"{path}: not a CAN database")
    for name in (ALERT, STATUS, SPEED, YAW_RATE):
        _check_message(db, name, path)
    return db


def _check_message(db: Database, name: str, path: Path) -> None:
    """A frame must exist as a classic 8-byte standard frame; protected ones need CRC/COUNTER."""
    try:
        message = db.get_message_by_name(name)
    except KeyError:
        raise FrameDefinitionError(f"{path}: no message {name}") from None
    if message.is_extended_frame or message.is_fd or message.length != FRAME_LENGTH:
        raise FrameDefinitionError(f"{path}: {name} must be a classic standard-id frame of 8 bytes")
    if name not in PROTECTED:
        return
    names = {s.name: s for s in message.signals}
    crc, counter = names.get("CRC"), names.get("COUNTER")
    if crc is None or (crc.start, crc.length, crc.byte_order) != (0, 8, "little_endian"):
        raise FrameDefinitionError(f"{path}: {name}.CRC must be byte 0 (start bit 0, 8 bits)")
    if counter is None or counter.length != 4:
        raise FrameDefinitionError(f"{path}: {name}.COUNTER must be a 4-bit signal")


def _retarget(db: Database, new_ids: Mapping[str, int | None], path: Path) -> None:
    for name, frame_id in new_ids.items():
        if frame_id is None:
            continue
        if not 0 <= frame_id <= MAX_STANDARD_ID:
            raise ValueError(f"{name}: id 0x{frame_id:X} is not an 11-bit CAN id")
        db.get_message_by_name(name).frame_id = frame_id
    ids = [m.frame_id for m in db.messages]
    clashes = sorted({f"0x{i:03X}" for i in ids if ids.count(i) > 1})
    if clashes:
        raise ValueError(f"{path}: frame ids used twice after re-targeting: {', '.join(clashes)}")
    db.refresh()


def _saturated(message: DbcMessage, values: Mapping[str, float]) -> dict[str, float]:
    """``values`` clamped into each signal's limits (±inf included); NaN raises ValueError."""
    out: dict[str, float] = {}
    for name, value in values.items():
        signal = message.get_signal_by_name(name)
        if math.isnan(value):
            # no number is right for "unknown"; sending a limit would be a false reading
            raise ValueError(f"{message.name}.{name}: value is NaN")
        low, high = _limits(signal)
        clamped = min(max(value, low), high)
        out[name] = round(clamped) if signal.scale == 1 and signal.offset == 0 else float(clamped)
    return out


def _limits(signal: Signal) -> tuple[float, float]:
    """The DBC's [minimum, maximum], narrowed to what the signal's bits can hold."""
    raw_low = -(2 ** (signal.length - 1)) if signal.is_signed else 0
    raw_high = 2 ** (signal.length - 1) - 1 if signal.is_signed else 2**signal.length - 1
    ends = sorted((raw_low * signal.scale + signal.offset, raw_high * signal.scale + signal.offset))
    low = ends[0] if signal.minimum is None else max(ends[0], signal.minimum)
    high = ends[1] if signal.maximum is None else min(ends[1], signal.maximum)
    return low, high


def _number(value: object) -> float | int:
    if isinstance(value, int | float):
        return value
    raise FrameError(f"signal value {value!r} is not a number")


def _can_message(message: DbcMessage, data: bytes) -> can.Message:
    return can.Message(arbitration_id=message.frame_id, data=data, is_extended_id=False,
                       dlc=FRAME_LENGTH)
