"""Where independent work runs: in this process one item after another (``LocalExecutor``), or as Ray
tasks (``satsfm.scaleout.RayExecutor``). Both give the same results; only their order of completion
differs, so callers key what they keep by the item's index.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol, TypeVar

Item = TypeVar("Item")
Result = TypeVar("Result")


class Executor(Protocol):
    name: str

    def map(self, fn: Callable[[Any, Item], Result], shared: Any,
            items: Sequence[Item]) -> Iterator[tuple[int, Result]]:  # fmt: skip
        """``fn(shared, item)`` for every item, yielded as ``(index, result)`` as each completes. ``shared``
        is sent once to where the work runs (Ray: its object store), ``fn`` is a module-level function."""
        ...


class LocalExecutor:
    """Every item in this process, in order."""

    name = "local"

    def map(self, fn: Callable[[Any, Item], Result], shared: Any,
            items: Sequence[Item]) -> Iterator[tuple[int, Result]]:  # fmt: skip
        for index, item in enumerate(items):
            yield index, fn(shared, item)
