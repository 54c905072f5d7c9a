"""Writing files so that an interruption never leaves a half-written one under the real name: a checkpoint, a
bundle's manifest, a demonstrations file or a report that something downstream takes for finished."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


def atomic_save(path: Path, save: Callable[[Path], None]) -> None:
    """Call ``save`` on a temporary name beside ``path``, then put the result in place in one step."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    save(tmp)
    os.replace(tmp, path)
