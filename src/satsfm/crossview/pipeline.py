"""``satsfm crossview``: every ground image of a site -> K pose hypotheses against its satellite rasters.

Writes ``OUT/crossview/hypotheses.json`` (all hypotheses, the site frame, the backend's settings),
``OUT/crossview/submission/<site>/<stem>.json`` (each image's top-1 as a WRIVA-CVGL prediction) and
``OUT/crossview/config.json``. A rerun with the same settings (the backend's defaults included) reuses the
finished hypotheses.
Given SfM submodels already built, each registered image's pitch and roll come from its submodel's
gravity (``sfm.submodel.gravity_pitch_roll_deg``) instead of the backend's own search, and where its
ground ends from the points it observes (``sfm.ground.ground_rows_of_submodels``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from satsfm.crossview.backends import Query, SearchArea, backend_settings, make_backend
from satsfm.crossview.hypotheses import HypothesisSet, read_hypotheses, write_hypotheses, write_top1_submission
from satsfm.crossview.tiling import site_frame, tile_raster
from satsfm.errors import SatsfmError
from satsfm.geo.raster import GeoRaster
from satsfm.io.jsonfile import read_json_object, write_json
from satsfm.io.site import Site, load_site
from satsfm.io.wriva import read_metadata
from satsfm.sfm.ground import ground_rows_of_submodels
from satsfm.sfm.submodel import Submodel, gravity_pitch_roll_deg

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CrossviewConfig:
    backend: str = "classical"
    top_k: int = 5
    cell_m: float = 70.0
    overlap: float = 0.5
    seed: int = 0
    backend_settings: dict = field(default_factory=dict)
    """Passed to the backend (e.g. the simulated backend's outlier_rate, sigma_m, ...)."""

    def to_dict(self) -> dict:
        return asdict(self)


def search_area(site: Site, conf: CrossviewConfig) -> SearchArea:
    rasters = tuple(GeoRaster(p) for p in site.raster_paths)
    frame = site_frame(list(rasters))
    cells = tuple(c for k, r in enumerate(rasters)
                  for c in tile_raster(r, k, frame, cell_m=conf.cell_m, overlap=conf.overlap))  # fmt: skip
    return SearchArea(site.root, frame, rasters, cells)


def _check_coverage(site: Site, area: SearchArea) -> None:
    """With reference metadata, refuse rasters that cover none of the cameras and warn about the rest."""
    points = [(e.lat_deg, e.lon_deg) for e in site.reference_extrinsics().values()]
    if not points:
        return
    lat, lon = np.array(points).T
    inside = np.zeros(len(points), bool)
    for r in area.rasters:
        inside |= r.contains_pixel(*r.pixel_from_lat_lon(lat, lon))
    if not inside.any():
        raise SatsfmError(f"site {site.root}: its satellite rasters do not cover any of its {len(points)} "
                          "reference cameras")  # fmt: skip
    if not inside.all():
        log.warning("crossview: %d of %d reference cameras lie outside every raster", (~inside).sum(), len(points))


def run(
    site_dir: str | Path,
    out_dir: str | Path,
    conf: CrossviewConfig | None = None,
    submodels: Sequence[Submodel] = (),
    reuse_from: str | Path | None = None,
) -> HypothesisSet:
    """``submodels``: the site's SfM submodels, when built (see the module docstring). ``reuse_from``:
    another run folder of the site whose hypotheses are copied when they ran with the same settings."""
    conf = conf or CrossviewConfig()
    site = load_site(site_dir, require_rasters=True)
    cv_dir = Path(out_dir) / "crossview"
    hyp_path = cv_dir / "hypotheses.json"
    gravity = {stem: (round(float(p), 4), round(float(r), 4))
               for stem, (p, r) in gravity_pitch_roll_deg(submodels).items()}  # fmt: skip
    ground_rows = {stem: np.round(rows, 1) for stem, rows in ground_rows_of_submodels(submodels).items()}
    ground_digest = hashlib.sha1()
    for stem, rows in sorted(ground_rows.items()):
        ground_digest.update(stem.encode() + rows.tobytes())
    backend = make_backend(conf.backend, top_k=conf.top_k, seed=conf.seed, **conf.backend_settings)
    # every setting the backend runs with, its defaults too (hypotheses of another version are not reused),
    # as JSON reads it back (tuples as lists)
    settings = json.loads(json.dumps({
        "site": str(site.root.resolve()), "crossview": conf.to_dict(), "backend": backend_settings(backend),
        "gravity_pitch_roll_deg": {stem: list(pr) for stem, pr in sorted(gravity.items())},
        "ground_rows_sha1": ground_digest.hexdigest()}))  # fmt: skip
    for folder in (cv_dir, *([Path(reuse_from) / "crossview"] if reuse_from is not None else [])):
        if (folder / "hypotheses.json").exists() and (folder / "config.json").exists() \
                and read_json_object(folder / "config.json") == settings:  # fmt: skip
            if folder != cv_dir:
                shutil.copytree(folder, cv_dir, dirs_exist_ok=True)
            log.info("crossview: reusing %s", folder / "hypotheses.json")
            return read_hypotheses(hyp_path)
    config_path = cv_dir / "config.json"
    area = search_area(site, conf)
    _check_coverage(site, area)
    started = time.perf_counter()
    queries = []
    for path in site.image_paths:
        ref_path = site.reference_paths.get(path.stem)
        meta = read_metadata(ref_path) if ref_path is not None else None
        queries.append(Query(path.stem, path, meta.intrinsics if meta is not None else None, meta,
                             gravity.get(path.stem), ground_rows.get(path.stem)))  # fmt: skip
    with tqdm(total=len(queries), desc=f"crossview {conf.backend}", unit="img", leave=False, disable=None) as bar:
        images = backend.localize_all(queries, area, lambda stem: bar.update())
    hyps = HypothesisSet(site.name, area.frame, conf.backend, images, settings["backend"])
    write_hypotheses(hyp_path, hyps)
    write_top1_submission(cv_dir / "submission" / site.name, hyps)
    write_json(config_path, settings)
    log.info(
        "crossview %s: %d images (%d with SfM gravity, %d with SfM ground), %d cells in %d raster(s), top-%d each, "
        "%.1f s -> %s",
        conf.backend, len(images), len(set(gravity) & set(images)), len(set(ground_rows) & set(images)),
        len(area.cells), len(area.rasters), conf.top_k,
        time.perf_counter() - started, cv_dir,
    )  # fmt: skip
    return hyps
