"""Progress bars for the long-running tools (tqdm, on stderr, hidden when not a terminal)."""

from __future__ import annotations

from typing import Any


def bar(total: int, desc: str, unit: str = "it", quiet: bool = False) -> Any:
    """A tqdm bar; ``disable=None`` hides it when stderr is not a terminal (CI, journald)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=True if quiet else None,
                dynamic_ncols=True, leave=False)
