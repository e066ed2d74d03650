"""WRIVA / WRIVA-CVGL site folders.

Layout (both spellings accepted)::

    <site>/ground/*.jpg|jpeg|png    or <site>/image/...         ground images
    <site>/maxar/*.tif|tiff          or <site>/maxar-optical/... satellite GeoTIFFs (one or more)
    <site>/reference/<stem>.json     or <stem>.json beside the image: optional metadata (ground truth)

The site's name is its folder's name. An image's *stem* (file name without extension) names it in
every artifact.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from satsfm.errors import SatsfmError
from satsfm.geo.raster import GeoRaster
from satsfm.io.wriva import WrivaExtrinsics, read_metadata

log = logging.getLogger(__name__)

IMAGE_DIRS = ("ground", "image")
RASTER_DIRS = ("maxar", "maxar-optical")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
RASTER_SUFFIXES = (".tif", ".tiff")


@dataclass(frozen=True)
class Site:
    """The files of one site folder. Paths are sorted by name."""

    root: Path
    name: str
    image_dir: Path
    image_paths: tuple[Path, ...]
    raster_paths: tuple[Path, ...]
    reference_paths: Mapping[str, Path]  # image stem -> metadata JSON

    @property
    def stems(self) -> tuple[str, ...]:
        return tuple(p.stem for p in self.image_paths)

    def reference_extrinsics(self) -> dict[str, WrivaExtrinsics]:
        """The reference pose of every image whose metadata has a lat/lon, by stem (others are logged)."""
        out = {}
        for stem, path in self.reference_paths.items():
            extrinsics = read_metadata(path).extrinsics
            if extrinsics is None:
                log.warning("reference %s has no lat/lon; image %s has no reference position", path, stem)
            else:
                out[stem] = extrinsics
        return out

    def image_path(self, stem: str) -> Path:
        for path in self.image_paths:
            if path.stem == stem:
                return path
        raise KeyError(stem)


def _first_dir(root: Path, names: tuple[str, ...]) -> Path | None:
    for name in names:
        if (root / name).is_dir():
            return root / name
    return None


def _files(folder: Path, suffixes: tuple[str, ...]) -> tuple[Path, ...]:
    return tuple(sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes))


def load_site(root: str | Path, *, require_rasters: bool = False) -> Site:
    """Index a site folder; raise :class:`SatsfmError` for a missing folder, no images or clashing names.

    ``require_rasters`` also demands at least one satellite GeoTIFF.
    """
    root = Path(root)
    if not root.is_dir():
        raise SatsfmError(f"site folder not found: {root}")
    image_dir = _first_dir(root, IMAGE_DIRS)
    if image_dir is None:
        raise SatsfmError(f"site {root} has no image folder (expected {' or '.join(d + '/' for d in IMAGE_DIRS)})")
    image_paths = _files(image_dir, IMAGE_SUFFIXES)
    if not image_paths:
        raise SatsfmError(f"site {root} has no images in {image_dir} (expected {', '.join(IMAGE_SUFFIXES)})")
    stems = [p.stem for p in image_paths]
    duplicates = sorted({s for s in stems if stems.count(s) > 1})
    if duplicates:
        raise SatsfmError(f"site {root}: several images share the stem {duplicates[0]!r}; stems must be unique")

    raster_dir = _first_dir(root, RASTER_DIRS)
    raster_paths = _files(raster_dir, RASTER_SUFFIXES) if raster_dir is not None else ()
    if require_rasters and not raster_paths:
        raise SatsfmError(
            f"site {root} has no satellite raster (expected *.tif in {' or '.join(d + '/' for d in RASTER_DIRS)})"
        )

    reference_dir = root / "reference"
    reference_paths: dict[str, Path] = {}
    for path in image_paths:
        for candidate in (reference_dir / f"{path.stem}.json", path.with_suffix(".json")):
            if candidate.is_file():
                reference_paths[path.stem] = candidate
                break
    return Site(
        root=root,
        name=root.resolve().name,
        image_dir=image_dir,
        image_paths=image_paths,
        raster_paths=raster_paths,
        reference_paths=reference_paths,
    )


@dataclass(frozen=True)
class RasterSummary:
    name: str
    width: int
    height: int
    bands: int
    dtype: str
    crs: str
    gsd_m: tuple[float, float]
    center_lat_lon: tuple[float, float]
    n_references_inside: int


@dataclass(frozen=True)
class SiteSummary:
    name: str
    n_images: int
    n_references: int  # reference files with a lat/lon
    rasters: tuple[RasterSummary, ...]


def summarize_site(site: Site) -> SiteSummary:
    """Open every raster and reference of a site (raising on bad ones) and count what lies where."""
    positions = list(site.reference_extrinsics().values())
    lat = np.array([e.lat_deg for e in positions])
    lon = np.array([e.lon_deg for e in positions])
    rasters = []
    for path in site.raster_paths:
        raster = GeoRaster(path)
        col, row = raster.pixel_from_lat_lon(lat, lon)
        rasters.append(
            RasterSummary(
                name=path.name,
                width=raster.width,
                height=raster.height,
                bands=raster.band_count,
                dtype=str(raster.dtype),
                crs=raster.crs_name,
                gsd_m=raster.gsd_m,
                center_lat_lon=raster.center_lat_lon,
                n_references_inside=int(raster.contains_pixel(col, row).sum()),
            )
        )
    return SiteSummary(site.name, len(site.image_paths), len(positions), tuple(rasters))
