"""The one ``--json`` convention: ``--json`` prints JSON to stdout, ``--json-out PATH`` (or a
command's ``--…-out PATH``) writes a file. A file that cannot be written is one line, exit 73."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from gpsguard.errors import CannotCreateError


def add_json_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--json`` and ``--json-out PATH`` for ``what`` (e.g. "the headline figures")."""
    parser.add_argument("--json", action="store_true", help=f"print {what} as JSON (stdout)")
    parser.add_argument("--json-out", type=Path, default=None, metavar="PATH",
                        help=f"write {what} as JSON to PATH")


def write_json(path: Path, document: Any, indent: int | None = 2) -> None:
    """``document`` as JSON in ``path``; CannotCreateError naming the path if it cannot be."""
    try:
        path.write_text(json.dumps(document, indent=indent) + "\n")
    except OSError as exc:
        raise CannotCreateError(f"cannot write {path}: {exc.strerror or exc}") from None
