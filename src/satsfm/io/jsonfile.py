"""JSON files with one-line errors for unreadable or malformed input."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from satsfm.errors import SatsfmError
from satsfm.io.atomic import write_whole


def read_text(path: str | Path, what: str = "file") -> str:
    """A UTF-8 text file's contents; one-line :class:`SatsfmError` for a missing or unreadable one
    (``what`` names it: ``"config file"``)."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SatsfmError(f"{what} not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SatsfmError(f"cannot read {what} {path}: {exc}") from None


def read_json_object(path: str | Path) -> dict[str, Any]:
    """Read a JSON file whose top level is an object; raise :class:`SatsfmError` otherwise."""
    path = Path(path)
    text = read_text(path)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SatsfmError(f"malformed JSON in {path}: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    if not isinstance(data, dict):
        raise SatsfmError(f"malformed JSON in {path}: expected an object at the top level, got {type(data).__name__}")
    return data


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (floats at full precision), creating parent folders; atomically (a
    reader, or a run killed meanwhile, sees the old file or the whole new one)."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    return write_whole(path, lambda partial: partial.write_text(text, encoding="utf-8"))


def json_number(value: Any, where: str) -> float | None:
    """A JSON value as a finite float (``None`` stays ``None``); ``where`` names it in the error."""
    if value is None:
        return None
    try:
        if isinstance(value, bool):
            raise TypeError
        value = float(value)
    except (TypeError, ValueError):
        raise SatsfmError(f"{where}: expected a number, got {value!r}") from None
    if not np.isfinite(value):
        raise SatsfmError(f"{where}: expected a finite number, got {value!r}")
    return value
