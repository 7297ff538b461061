"""Errors a user can act on, each with its sysexits.h code; ``gpsguard`` prints them as one line.

A command raises one of these (or ``ConfigError``, exit 78) instead of letting an ``OSError``
or a library's exception end in a traceback; ``gpsguard.cli.main`` prints ``gpsguard
<command>: <message>`` and exits with the error's ``exit_code``.
"""

from __future__ import annotations

EX_USAGE = 64
"""sysexits.h: the command line was wrong (argparse itself exits 2)."""
EX_DATAERR = 65
"""sysexits.h: the input data was incorrect."""
EX_NOINPUT = 66
"""sysexits.h: an input file did not exist or was not readable."""
EX_UNAVAILABLE = 69
"""sysexits.h: a device or service is unavailable (CAN interface, serial port, gpsd)."""
EX_CANTCREAT = 73
"""sysexits.h: an output file or folder cannot be created."""
EX_CONFIG = 78
"""sysexits.h: configuration error. The systemd unit does not restart on it."""


class CommandError(Exception):
    """A failure the message explains in full; ``exit_code`` is its sysexits.h code."""

    exit_code = 1


class BadInputError(CommandError, ValueError):
    """A file or argument the user gave cannot be used; the message says which and why.

    ``gpsguard <command>`` prints it as one line and exits with ``EX_DATAERR`` (65) when the
    command does not handle it itself, so a wrong session folder or model file never ends
    in a traceback."""

    exit_code = EX_DATAERR


class NoInputError(CommandError):
    """An input file that does not exist or cannot be read (``EX_NOINPUT``, 66)."""

    exit_code = EX_NOINPUT


class UnavailableError(CommandError):
    """A device or service that cannot be opened: CAN, a serial port, gpsd (``EX_UNAVAILABLE``)."""

    exit_code = EX_UNAVAILABLE


class CannotCreateError(CommandError):
    """An output file or folder that cannot be written (``EX_CANTCREAT``, 73)."""

    exit_code = EX_CANTCREAT


def no_input(path: object, exc: OSError, what: str = "") -> NoInputError:
    """``cannot read [what ]PATH: reason`` for a failed open of an input file."""
    return NoInputError(f"cannot read {what + ' ' if what else ''}{path}: {exc.strerror or exc}")


class ConfigError(CommandError):
    """A config file that cannot be used. ``key`` is the dotted key, or None for the file.

    Printed as ``FILE: KEY: REASON``; exits ``EX_CONFIG`` (78), which the unit's
    ``RestartPreventExitStatus`` keeps from being restarted in a loop."""

    exit_code = EX_CONFIG

    def __init__(self, path: object, key: str | None, reason: str) -> None:
        self.path = str(path)
        self.key = key
        self.reason = reason
        super().__init__(f"{self.path}: {key}: {reason}" if key else f"{self.path}: {reason}")
