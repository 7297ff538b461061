"""argparse types for numbers: a value out of range is a usage error (exit 2), not a traceback.

``type=positive_float`` and friends reject NaN, infinities and out-of-range values with
argparse's own message (``argument --speed: must be a positive number, got '0'``).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _number(text: str, convert: Callable[[str], float], ok: Callable[[float], bool],
            wanted: str) -> float:
    try:
        value = convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {wanted}, got {text!r}") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"must be {wanted}, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number above 0."""
    return _number(text, float, lambda v: v > 0, "a positive number")


def non_negative_float(text: str) -> float:
    """A finite number, 0 or more."""
    return _number(text, float, lambda v: v >= 0, "a number, 0 or more")


def finite_float(text: str) -> float:
    """Any finite number."""
    return _number(text, float, lambda v: True, "a finite number")


def fraction(text: str) -> float:
    """A number from 0 to 1."""
    return _number(text, float, lambda v: 0 <= v <= 1, "a fraction from 0 to 1")


def positive_int(text: str) -> int:
    """An integer, 1 or more."""
    return int(_number(text, int, lambda v: v >= 1, "an integer, 1 or more"))


def non_negative_int(text: str) -> int:
    """An integer, 0 or more."""
    return int(_number(text, int, lambda v: v >= 0, "an integer, 0 or more"))
