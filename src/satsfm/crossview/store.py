"""Each image's hypotheses kept as it is finished, so that an interrupted cross-view run redoes only the
images it had not finished.

``OUT/crossview/images/`` holds ``settings.json`` (everything the hypotheses depend on: the stage's
settings and the digest of every image's query) and per finished image ``<stem>.json`` (its entry of
``hypotheses.json``) with, where its backend keeps more of it, ``<stem>.npz`` (the classical matcher: what
the view taught the ground map). Both are written whole or not at all, the JSON last: an image is finished
when its JSON is there. A folder written under other settings is emptied first.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from satsfm.crossview.hypotheses import ImageHypotheses
from satsfm.errors import SatsfmError
from satsfm.io.atomic import write_whole
from satsfm.io.jsonfile import read_json_object, write_json

if TYPE_CHECKING:
    from satsfm.crossview.backends import Query


class ImageStore:
    """Finished images of one cross-view run; ``progress(stem)`` is called as each image is taken from the
    folder (``finished``) or kept (``finish``). With no folder, nothing is kept (one pass in memory)."""

    def __init__(self, folder: str | Path | None = None, settings: Mapping | None = None,
                 progress: Callable[[str], None] = lambda stem: None) -> None:  # fmt: skip
        self.folder = None if folder is None else Path(folder)
        self.progress = progress
        self.resumed = 0
        """Images taken from the folder, finished by an earlier run."""
        self.done = 0
        """Images finished by this run."""
        if self.folder is None:
            return
        settings = dict(settings or {})
        settings_path = self.folder / "settings.json"
        if self.folder.exists() and (not settings_path.exists() or read_json_object(settings_path) != settings):
            shutil.rmtree(self.folder)
        if not settings_path.exists():
            write_json(settings_path, settings)

    def finished(self, stem: str) -> tuple[ImageHypotheses, dict[str, np.ndarray]] | None:
        """An image an earlier run finished: its hypotheses and what its backend kept beside them, or None."""
        if self.folder is None:
            return None
        path = self.folder / f"{stem}.json"
        if not path.exists():
            return None
        extras_path = path.with_suffix(".npz")
        extras: dict[str, np.ndarray] = {}
        if extras_path.exists():
            try:
                with np.load(extras_path) as arrays:
                    extras = {key: arrays[key] for key in arrays.files}
            except (OSError, ValueError) as exc:
                raise SatsfmError(f"cannot read {extras_path}: {exc} (delete it to redo {stem})") from None
        self.resumed += 1
        self.progress(stem)
        return ImageHypotheses.from_dict(stem, read_json_object(path)), extras

    def split(self, queries: Sequence[Query]) -> tuple[dict[str, tuple[ImageHypotheses, dict[str, np.ndarray]]],
                                                     list[Query]]:  # fmt: skip
        """The queries an earlier run finished (by stem, as ``finished`` gives them) and those still to do."""
        finished, todo = {}, []
        for query in queries:
            if (record := self.finished(query.stem)) is None:
                todo.append(query)
            else:
                finished[query.stem] = record
        return finished, todo

    def finish(self, result: ImageHypotheses, extras: Mapping[str, np.ndarray] | None = None) -> None:
        """Keep an image's hypotheses (and its backend's ``extras``) as it is finished."""
        if self.folder is not None:
            path = self.folder / f"{result.stem}.json"
            if extras:
                arrays = dict(extras)
                write_whole(path.with_suffix(".npz"), lambda partial: _save_npz(partial, arrays))
            write_json(path, result.to_dict())
        self.done += 1
        self.progress(result.stem)


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``arrays`` as an ``.npz`` at exactly ``path`` (``np.savez`` given a name would add the suffix)."""
    with path.open("wb") as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]
