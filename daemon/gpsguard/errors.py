"""Errors that mean the input was bad, not the program."""

from __future__ import annotations


class BadInputError(ValueError):
    """A file or argument the user gave cannot be used; the message says which and why.

    ``gpsguard <command>`` prints it as one line and exits with ``EX_DATAERR`` (65) when the
    command does not handle it itself, so a wrong session folder or model file never ends
    in a traceback."""
