"""The cross-view backend interface and its registry.

A backend turns one :class:`Query` (a ground image, what is known about its camera) into ranked
hypotheses against the site's satellite cells (:class:`SearchArea`), and a site's queries all at once
(``localize_all``: where what some images show helps the others; else :func:`localize_each`). Each
is built by :func:`make_backend` from the stage's config, which holds its settings.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from satsfm.crossview.hypotheses import Hypothesis, ImageHypotheses
from satsfm.crossview.store import ImageStore
from satsfm.crossview.tiling import Cell
from satsfm.executor import Executor, LocalExecutor
from satsfm.geo.enu import LocalEnu
from satsfm.geo.raster import GeoRaster
from satsfm.io.wriva import WrivaIntrinsics

if TYPE_CHECKING:
    from satsfm.crossview.config import CrossviewConfig


@dataclass(frozen=True)
class Query:
    """One ground image to localise: what inference knows of it (never its ground truth)."""

    stem: str
    image_path: Path
    intrinsics: WrivaIntrinsics | None
    """Its camera (OpenCV pixels and distortion), None when unknown (a backend then searches the field of
    view)."""
    intrinsics_source: str = "none"
    """Where the camera came from: ``calibration``, ``sfm`` (SfM's refined camera), an EXIF prior
    (``satsfm.camera.prior``: ``exif-35mm``, ...), or ``none``."""
    gravity_pitch_roll_deg: tuple[float, float] | None = None
    """Pitch and roll from an SfM submodel's gravity, when one exists."""
    ground_rows_px: np.ndarray | None = None
    """Per image column, the row below which SfM says the image sees ground (NaN: no evidence), when an
    SfM submodel holds the image (``satsfm.sfm.ground``)."""
    camera_height_m: float | None = None
    """Its height above the ground, m, where an aligned SfM model measured it
    (``satsfm.alignment.heights.measured_heights_m``); None: the backend's prior. The classical matcher's
    ground-plane view takes it; the learned backend keeps the height its models were trained at."""


@dataclass(frozen=True)
class SearchArea:
    """The site's rasters, their cells and the local ENU frame hypotheses are expressed in."""

    site_root: Path
    frame: LocalEnu
    rasters: tuple[GeoRaster, ...]
    cells: tuple[Cell, ...]
    cache_dir: Path | None = None
    """Where what a backend computes once per area (a trained model's satellite features) is kept for later
    runs and taken from; none: computed every run."""

    @cached_property
    def _centres_enu_m(self) -> np.ndarray:
        return np.array([c.center_enu_m for c in self.cells])

    @cached_property
    def bounds_enu_m(self) -> tuple[float, float, float, float]:
        """(east min, east max, north min, north max) of all cells."""
        corners = np.concatenate([c.footprint_enu_m for c in self.cells])
        return (float(corners[:, 0].min()), float(corners[:, 0].max()),
                float(corners[:, 1].min()), float(corners[:, 1].max()))  # fmt: skip

    def cell_at(self, east_m: float, north_m: float) -> Cell:
        """The cell whose centre is nearest to a point."""
        centres = self._centres_enu_m
        return self.cells[int(np.argmin(np.hypot(centres[:, 0] - east_m, centres[:, 1] - north_m)))]

    def hypothesis(self, east_m: float, north_m: float, heading_deg: float, score: float, backend: str) -> Hypothesis:
        lat, lon, _ = self.frame.lla_from_enu([east_m, north_m, 0.0])
        heading = float((heading_deg + 180.0) % 360.0 - 180.0)
        return Hypothesis(float(east_m), float(north_m), float(lat), float(lon), heading, float(score),
                          self.cell_at(east_m, north_m).id, backend)  # fmt: skip


class Backend(Protocol):
    """A backend: built from the stage's config (``make_backend``), it localises a site's queries."""

    name: str
    simulation: bool
    searches_pitch: bool
    """Whether it searches the pitch about a query's gravity (what judges the gravity:
    ``satsfm.crossview.gravity``)."""

    def localize(self, query: Query, area: SearchArea) -> ImageHypotheses: ...

    def localize_all(self, queries: Sequence[Query], area: SearchArea, store: ImageStore | None = None,
                     executor: Executor | None = None) -> dict[str, ImageHypotheses]:  # fmt: skip
        """Every query's hypotheses by stem, in the queries' order. Images ``store`` holds as finished are
        taken from it and each image is kept there as it finishes; independent images run on ``executor``
        (this process by default)."""
        ...


def localize_each(backend: Backend, queries: Sequence[Query], area: SearchArea, store: ImageStore | None = None,
                  executor: Executor | None = None) -> dict[str, ImageHypotheses]:  # fmt: skip
    """``localize_all`` of a backend whose images do not depend on each other."""
    store = store or ImageStore()
    finished, todo = store.split(queries)
    results = {stem: hyps for stem, (hyps, _) in finished.items()}
    for index, result in (executor or LocalExecutor()).map(_localize_one, (backend, area), todo):
        store.finish(result)
        results[todo[index].stem] = result
    return {q.stem: results[q.stem] for q in queries}


def _localize_one(shared: tuple[Backend, SearchArea], query: Query) -> ImageHypotheses:
    backend, area = shared
    return backend.localize(query, area)


def part_settings(conf: CrossviewConfig, name: str) -> dict:
    """What cross-view backend ``name`` runs with under ``conf``: its section, hypotheses per image, seed, and
    a trained backend's weights by their digest (retrained weights in the same folder are other hypotheses)."""
    section = getattr(conf, name, None)
    settings = {} if section is None else asdict(section)
    if name == "learned":
        from satsfm.learned.backend import weights_of

        settings["weights_sha1"] = weights_of(conf.learned.weights_path()).sha1
        fine = conf.learned.fine_weights_path()
        if fine is not None:
            settings["fine_weights_sha1"] = weights_of(fine, "fine").sha1
    return {"top_k": conf.top_k, "seed": conf.seed, **settings}


def backend_settings(conf: CrossviewConfig) -> dict:
    """What the chosen backend runs with, and whether it is a simulation (recorded with its hypotheses);
    the ``ensemble``'s: each part's and its calibration's digest."""
    from satsfm.crossview.config import ENSEMBLE_PARTS

    name = conf.satellite_backend
    if name == "ensemble":
        from satsfm.crossview.ensemble import calibration_file

        path = calibration_file(conf)
        settings: dict = {part: part_settings(conf, part) for part in ENSEMBLE_PARTS}
        settings["calibration_sha1"] = hashlib.sha1(path.read_bytes()).hexdigest()
        settings = {**asdict(conf.ensemble), **settings, "top_k": conf.top_k, "seed": conf.seed}
    else:
        settings = {"top_k": conf.top_k, "seed": conf.seed} if name is None else part_settings(conf, name)
    if conf.with_gps:
        settings["gps"] = asdict(conf.gps)
    return {"simulation": name == "simulated", **settings}


def runs_classical(conf: CrossviewConfig) -> bool:
    """Whether the backend ``conf`` names runs the classical matcher, alone or in the ensemble: the one
    backend that warps its views at a query's measured height (``Query.camera_height_m``), and whose
    seconds an image pay for worker processes (``satsfm.executor.worker_pool``, about 0.5 s to start a
    round of images; the simulation's images take milliseconds, the learned backend's network runs on
    threads of its own, and ``gps`` alone matches nothing)."""
    return conf.validated().satellite_backend in ("classical", "ensemble")


def make_backend(conf: CrossviewConfig) -> Backend | None:
    """The cross-view backend ``conf.backend`` names, with its settings (None for ``gps`` alone); a
    one-line error for an unknown one."""
    from satsfm.crossview.classical import ClassicalBackend
    from satsfm.crossview.simulated import SimulatedBackend

    name = conf.validated().satellite_backend
    if name == "classical":
        return ClassicalBackend(conf.top_k, conf.seed, conf.classical)
    if name == "simulated":
        return SimulatedBackend(conf.top_k, conf.seed, conf.simulated)
    if name == "learned":
        from satsfm.learned.backend import LearnedBackend

        return LearnedBackend(conf.top_k, conf.seed, conf.learned)
    if name == "ensemble":
        from satsfm.crossview.ensemble import EnsembleBackend

        return EnsembleBackend(conf)
    return None
