"""Derive this folder's fixtures from gpsd's regression logs (``test/daemon/`` of gpsd's source).

    python tests/data/gpsd/derive.py GPSD_CORPUS_DIR

Each fixture keeps a log's header comments (device, submitter, date) and, of its sentences, the
GGA and RMC ones, unchanged, of its first ``FIXES`` fixes (all of them when it has fewer).
Deterministic: running it again gives the same bytes.
"""

from __future__ import annotations

import sys
from pathlib import Path

FIXTURES = {"bundg_zeus_9.log": "bundg_zeus_9.nmea", "tn204.log": "tn204.nmea"}
FIXES = 60
"""Fixes kept per log: counted by the GGA sentences."""
KEPT = ("GGA", "RMC")


def derive(source: Path) -> bytes:
    """The header comments (bytes as they are) and the kept sentences, CRLF."""
    lines = source.read_bytes().splitlines()
    header = [line for line in lines if line.startswith(b"#")]
    kept: list[bytes] = []
    fixes = 0
    for line in lines:
        if not line.startswith(b"$") or line[3:6].decode("ascii", "replace") not in KEPT:
            continue
        if line[3:6] == b"GGA":
            fixes += 1
            if fixes > FIXES:
                break
        kept.append(line)
    return b"\r\n".join(header + kept) + b"\r\n"


def main(argv: list[str]) -> int:
    corpus = Path(argv[1])
    here = Path(__file__).parent
    for name, out in FIXTURES.items():
        (here / out).write_bytes(derive(corpus / name))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
