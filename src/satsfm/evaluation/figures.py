"""Matplotlib for the evaluation's and the report's figures, an optional extra (``satsfm[report]``)."""

from __future__ import annotations

import functools
import logging
from typing import Any

log = logging.getLogger(__name__)


@functools.cache
def pyplot() -> Any | None:
    """``matplotlib.pyplot`` on the Agg backend, or None (said once) when the ``report`` extra is missing:
    the figures are then left out, the tables and the map are not."""
    try:
        import matplotlib
    except ImportError:
        log.warning("figures left out: matplotlib is not installed (pip install 'satsfm[report]')")
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
