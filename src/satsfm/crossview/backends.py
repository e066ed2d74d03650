"""The cross-view backend interface and its registry.

A backend turns one :class:`Query` (a ground image, what is known about its camera) into ranked
hypotheses against the site's satellite cells (:class:`SearchArea`), and a site's queries all at once
(``localize_all``: where what some images show helps the others; else :func:`localize_each`). Backends
register under a name (``@register("classical")``) and are built by :func:`make_backend` from the
stage's config.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Protocol

import numpy as np

from satsfm.crossview.hypotheses import Hypothesis, ImageHypotheses
from satsfm.crossview.tiling import Cell
from satsfm.errors import SatsfmError
from satsfm.geo.enu import LocalEnu
from satsfm.geo.raster import GeoRaster
from satsfm.io.wriva import WrivaIntrinsics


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


@dataclass(frozen=True)
class SearchArea:
    """The site's rasters, their cells and the local ENU frame hypotheses are expressed in."""

    site_root: Path
    frame: LocalEnu
    rasters: tuple[GeoRaster, ...]
    cells: tuple[Cell, ...]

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
    """Keeps every constructor setting as an attribute of the same name (``backend_settings`` reads them)."""

    name: str

    def localize(self, query: Query, area: SearchArea) -> ImageHypotheses: ...

    def localize_all(
        self, queries: Sequence[Query], area: SearchArea, progress: Callable[[str], None] = ...
    ) -> dict[str, ImageHypotheses]:
        """Every query's hypotheses by stem, in the queries' order; ``progress(stem)`` as each image is done."""
        ...


def localize_each(backend: Backend, queries: Sequence[Query], area: SearchArea,
                  progress: Callable[[str], None] = lambda stem: None) -> dict[str, ImageHypotheses]:  # fmt: skip
    """``localize_all`` of a backend whose images do not depend on each other."""
    results = {}
    for query in queries:
        results[query.stem] = backend.localize(query, area)
        progress(query.stem)
    return results


def backend_settings(backend: Backend) -> dict:
    """What a backend was built with, and whether it is a simulation (recorded with its hypotheses)."""
    settings = {name: getattr(backend, name) for name in inspect.signature(type(backend)).parameters}
    return {"simulation": bool(getattr(backend, "simulation", False)), **settings}


_REGISTRY: dict[str, Callable[..., Backend]] = {}


def register(name: str) -> Callable:
    def decorate(factory: Callable[..., Backend]) -> Callable[..., Backend]:
        _REGISTRY[name] = factory
        return factory

    return decorate


def make_backend(name: str, **settings) -> Backend:
    _load_builtin()
    if name not in _REGISTRY:
        raise SatsfmError(f"unknown cross-view backend {name!r} (known: {', '.join(sorted(_REGISTRY))})")
    factory = _REGISTRY[name]
    accepted = inspect.signature(factory).parameters
    unknown = sorted(set(settings) - set(accepted))
    if unknown:
        raise SatsfmError(f"cross-view backend {name!r} has no setting {', '.join(unknown)} "
                          f"(it takes: {', '.join(accepted)})")  # fmt: skip
    return factory(**settings)


def _load_builtin() -> None:
    from satsfm.crossview import classical, simulated  # noqa: F401  (they register themselves)
