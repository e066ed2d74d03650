"""The ``ensemble`` cross-view backend: the ``classical`` and the ``learned`` backends on every image, their
hypotheses pooled on one scale.

Each part runs with its own section's settings (``CrossviewConfig.classical``, ``.learned``) and gives up to
``top_k`` hypotheses; each hypothesis' score goes through that part's map of the score calibration
(``satsfm.crossview.calibration``, fitted by ``satsfm calibrate`` on posed sites with the same settings) for
the image's condition (matched with its SfM submodel's gravity or by itself) to its chance of lying within
5 m of the camera, and states that map's spread (how far the part's right hypotheses lie from their cameras)
as its uncertainty ``sigma_m``. An image's pooled hypotheses (up to ``2 top_k``) are ranked by that
probability, keep the part that made them as their ``backend``, and the consensus weighs them by it
(``consensus.kde.Hypotheses.prior_weight``) and by their stated uncertainty. The image's pitch is that of
its best hypothesis' part, its confidence that hypothesis' probability, its status both parts'. A part's
fallback (an image it could not localise) is dropped; the image is a fallback when both parts give one.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from satsfm.crossview.backends import Backend, Query, SearchArea, make_backend, part_settings
from satsfm.crossview.calibration import CONDITIONS, Calibration, calibration_path, condition_of, read_calibration
from satsfm.crossview.config import ENSEMBLE_PARTS
from satsfm.crossview.hypotheses import FALLBACK_BACKEND, ImageHypotheses
from satsfm.crossview.store import ImageStore
from satsfm.errors import SatsfmError
from satsfm.executor import Executor
from satsfm.learned.config import SHIPPED_DIR

if TYPE_CHECKING:
    from satsfm.crossview.config import CrossviewConfig

NAME = "ensemble"
_LOCATION_KEYS = ("weights", "fine_weights", "device", "threads")
"""Settings that say where a part's weights lie or how it runs, not what it computes: a calibration made
with the weights elsewhere (their digests are compared) or on another device still holds."""


def _compared(settings: Mapping) -> dict:
    """Settings as JSON reads them back, without ``_LOCATION_KEYS``."""
    return {k: v for k, v in json.loads(json.dumps(settings)).items() if k not in _LOCATION_KEYS}


def check_calibration(calibration: Calibration, conf: CrossviewConfig, path: Path) -> None:
    """A one-line error when ``calibration`` lacks a part's map in a condition or was fitted with other
    settings of it."""
    for part in ENSEMBLE_PARTS:
        for condition in CONDITIONS:
            if part not in calibration.maps.get(condition, {}):
                raise SatsfmError(f"score calibration {path} has no {condition} map for the {part} backend")
        if _compared(calibration.settings.get(part, {})) != _compared(part_settings(conf, part)):
            raise SatsfmError(f"score calibration {path} was fitted with other settings of the {part} backend "
                              "(weights, top_k or its section): run satsfm calibrate with these")  # fmt: skip


def calibration_file(conf: CrossviewConfig) -> Path:
    """The ensemble's score calibration file: the one given, else the one satsfm ships for its shipped models
    (``learned.config.SHIPPED_DIR``); a one-line error when it is not there, or none is given beside models
    of the user's own."""
    if conf.ensemble.calibration is not None:
        return calibration_path(conf.ensemble.calibration)
    if not conf.learned.shipped:
        raise SatsfmError("the ensemble backend needs a score calibration of these models (--score-calibration "
                          "CAL, from satsfm calibrate)")  # fmt: skip
    return calibration_path(SHIPPED_DIR / "calibration.json")


class EnsembleBackend:
    name = NAME
    simulation = False
    searches_pitch = True  # its classical part does

    def __init__(self, conf: CrossviewConfig) -> None:
        path = calibration_file(conf)
        self.calibration = read_calibration(path)
        check_calibration(self.calibration, conf, path)
        self.parts: dict[str, Backend] = {}
        for name in ENSEMBLE_PARTS:
            part = make_backend(replace(conf, backend=name))
            assert part is not None  # every part matches the satellite
            self.parts[name] = part

    def localize(self, query: Query, area: SearchArea) -> ImageHypotheses:
        return self.pooled({name: part.localize(query, area) for name, part in self.parts.items()},
                           condition_of(query.gravity_pitch_roll_deg))  # fmt: skip

    def localize_all(self, queries: Sequence[Query], area: SearchArea, store: ImageStore | None = None,
                     executor: Executor | None = None) -> dict[str, ImageHypotheses]:  # fmt: skip
        """Each part on every query, then pooled. Each part keeps its finished images in a folder of its own
        inside ``store``'s (the first part's progress is the store's)."""
        store = store or ImageStore()
        results: dict[str, dict[str, ImageHypotheses]] = {}
        for k, (name, part) in enumerate(self.parts.items()):
            folder = None if store.folder is None else store.folder / name
            part_store = ImageStore(folder, {"part": name}, store.progress if k == 0 else lambda stem: None)
            results[name] = part.localize_all(queries, area, part_store, executor)
            if k == 0:
                store.resumed, store.done = part_store.resumed, part_store.done
        return {q.stem: self.pooled({name: results[name][q.stem] for name in self.parts},
                                    condition_of(q.gravity_pitch_roll_deg)) for q in queries}  # fmt: skip

    def pooled(self, parts: Mapping[str, ImageHypotheses], condition: str) -> ImageHypotheses:
        """One image's parts' hypotheses on one scale (module docstring), by the maps of its ``condition``
        (``calibration.CONDITIONS``)."""
        maps = {name: self.calibration.score_map(name, condition) for name in parts}
        ranked = sorted(((float(maps[name].probability(h.score)), name, h) for name, im in parts.items()
                         for h in im.hypotheses if h.backend != FALLBACK_BACKEND), key=lambda t: -t[0])  # fmt: skip
        status = "; ".join(f"{name}: {im.status}" for name, im in parts.items())
        if not ranked:  # every part's fallback: the first's stands in
            first = next(iter(parts.values()))
            return ImageHypotheses(first.stem, first.hypotheses[:1], 0.0, f"fallback: {status}", 0.0)
        probability, name, _ = ranked[0]
        hyps = tuple(replace(h, probability=p, sigma_m=maps[part].spread_m) for p, part, h in ranked)
        return ImageHypotheses(parts[name].stem, hyps, parts[name].pitch_deg, status, probability)
