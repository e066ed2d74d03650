"""Wall time of a run's stages and steps, for their summaries."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator


@contextlib.contextmanager
def timed(timings: dict[str, float], name: str, then: Callable[[], object] = lambda: None) -> Iterator[None]:
    """Record the block's wall time as ``timings[name + "_s"]`` (seconds), then call ``then``."""
    t0 = time.perf_counter()
    yield
    timings[f"{name}_s"] = time.perf_counter() - t0
    then()
