"""Files written whole or not at all: a reader, or a run killed meanwhile, sees the old file or the whole
new one."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


def write_whole(path: str | Path, write: Callable[[Path], object]) -> Path:
    """``write(partial)`` writes the file to a hidden name beside ``path``, which then replaces ``path``
    (creating parent folders)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial")
    write(partial)
    os.replace(partial, path)
    return path
