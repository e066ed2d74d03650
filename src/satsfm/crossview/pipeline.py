"""``satsfm crossview``: every ground image of a site -> K pose hypotheses against its satellite rasters.

Writes ``OUT/crossview/hypotheses.json`` (all hypotheses, the site frame, the backend's settings),
``OUT/crossview/submission/<site>/<stem>.json`` (each image's top-1 as a WRIVA-CVGL prediction),
``OUT/crossview/config.json`` and, for a trained backend, ``OUT/crossview/satellite/`` (its models'
satellite features, taken up again by a later run on the same rasters and by ``reuse_from``'s). A rerun
with the same settings (the backend's defaults included) reuses the finished hypotheses, and one after an
interrupted run the images it finished (``satsfm.crossview.store``).
Each image's camera is the user's calibration, else its SfM camera when a submodel registered it, else
its EXIF prior (``satsfm.camera.prior``), else unknown. Given SfM submodels, each registered image's pitch
and roll come from its submodel's gravity (``sfm.submodel.gravity_pitch_roll_deg``) instead of the
backend's own search, unless the pitches its images settle on reject that gravity
(``satsfm.crossview.gravity``: they are then matched again without it, ``OUT/crossview/gravity.json``),
and where its ground ends from the points it observes (``sfm.ground.ground_rows_of_submodels``). With
``gps`` (alone or pooled, ``satsfm.gps.source``) each image's EXIF GPS fix is a hypothesis too; alone, the
site needs no raster (its frame is then at the fixes' median). Nothing here reads the site's
``reference/``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from satsfm.camera.prior import NO_PRIOR, read_image_cameras
from satsfm.crossview.backends import (
    Backend,
    Query,
    SearchArea,
    backend_settings,
    make_backend,
    runs_classical,
)
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.gravity import GravityCheck, check_gravity
from satsfm.crossview.hypotheses import (
    HypothesisSet,
    ImageHypotheses,
    read_hypotheses,
    write_hypotheses,
    write_top1_submission,
)
from satsfm.crossview.store import ImageStore
from satsfm.crossview.tiling import site_frame, tile_raster
from satsfm.errors import SatsfmError
from satsfm.executor import Executor, worker_pool
from satsfm.geo.raster import GeoRaster
from satsfm.gps.source import frame_of_fixes, gps_hypotheses, pooled, read_fixes
from satsfm.io.jsonfile import read_json_object, write_json
from satsfm.io.site import Site, load_site
from satsfm.sfm.ground import ground_rows_of_submodels
from satsfm.sfm.submodel import Submodel, gravity_by_submodel, gravity_pitch_roll_deg, intrinsics_of_submodels

log = logging.getLogger(__name__)

_INTRINSIC_FLOATS = ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "p1", "p2")
WITHOUT_GRAVITY = "images-without-gravity"
"""Where the images matched again without their submodel's gravity are kept as they finish."""


def search_area(site: Site, conf: CrossviewConfig) -> SearchArea:
    rasters = tuple(GeoRaster(p) for p in site.raster_paths)
    frame = site_frame(list(rasters))
    cells = tuple(c for k, r in enumerate(rasters)
                  for c in tile_raster(r, k, frame, cell_m=conf.cell_m, overlap=conf.overlap))  # fmt: skip
    return SearchArea(site.root, frame, rasters, cells)


def _check_rasters(area: SearchArea) -> None:
    """Refuse a raster that holds no valid pixel (all nodata or transparent): nothing to match against."""
    for raster in area.rasters:
        if raster.valid_fraction() == 0.0:
            raise SatsfmError(f"raster {raster.path} holds no valid pixel (all nodata)")


def image_queries(site: Site, submodels: Sequence[Submodel] = (), calibration: str | Path | None = None,
                  heights_m: Mapping[str, float] | None = None) -> list[Query]:  # fmt: skip
    """The backend's query of every image: its camera (module docstring), SfM's gravity and ground rows, and
    its height above the ground where ``heights_m`` (by stem, m) measured it."""
    cameras, _ = read_image_cameras(site, calibration)
    sfm_cameras = intrinsics_of_submodels(submodels)
    gravity = {stem: (round(float(p), 4), round(float(r), 4))
               for stem, (p, r) in gravity_pitch_roll_deg(submodels).items()}  # fmt: skip
    ground_rows = {stem: np.round(rows, 1) for stem, rows in ground_rows_of_submodels(submodels).items()}
    queries = []
    for path in site.image_paths:
        camera = cameras.get(path.name)
        if camera is not None and camera.calibrated:
            k, source = camera.intrinsics, camera.source
        elif path.stem in sfm_cameras:  # rounded, as gravity: a second SfM pass that changed nothing reuses
            k, source = replace(sfm_cameras[path.stem], **{f: round(getattr(sfm_cameras[path.stem], f), 6)
                                                          for f in _INTRINSIC_FLOATS}), "sfm"  # fmt: skip
        elif camera is not None:
            k, source = camera.intrinsics, camera.source
        else:
            k, source = None, NO_PRIOR  # unreadable: the backend says so
        queries.append(Query(path.stem, path, k, source, gravity.get(path.stem), ground_rows.get(path.stem),
                             (heights_m or {}).get(path.stem)))  # fmt: skip
    return queries


def _without_rejected_gravity(queries: Sequence[Query], images: dict[str, ImageHypotheses],
                              checks: Sequence[GravityCheck], backend: Backend, area: SearchArea, cv_dir: Path,
                              settings: dict, executor: Executor | None,
                              ) -> tuple[dict[str, ImageHypotheses], int]:  # fmt: skip
    """``images`` with those of each submodel whose gravity was not kept matched again without it, their
    status saying so (``satsfm.crossview.gravity``), and how many were."""
    rejected = {stem: check for check in checks if not check.kept for stem in check.stems}
    for check in checks:
        log.info("crossview: %s", check.describe() + ("" if check.kept else "; its images matched again without it"))
    if not rejected:
        return images, 0
    redo = [replace(q, gravity_pitch_roll_deg=None) for q in queries if q.stem in rejected]
    with tqdm(total=len(redo), desc="crossview without gravity", unit="img", leave=False, disable=None) as bar:
        store = ImageStore(cv_dir / WITHOUT_GRAVITY, settings | {"without_gravity": sorted(rejected)},
                           lambda stem: bar.update())  # fmt: skip
        again = backend.localize_all(redo, area, store, executor)
    return {stem: replace(again[stem], status=f"{rejected[stem].describe()}; {again[stem].status}")
            if stem in again else hyps for stem, hyps in images.items()}, len(again)  # fmt: skip


def images_with_sfm_gravity(submodels: Sequence[Submodel], out_dir: str | Path) -> set[str]:
    """The stems of the images the cross-view run in ``out_dir`` on ``submodels`` matched with their SfM
    submodel's gravity: those given one (``gravity_by_submodel``, as ``image_queries``), but those of the
    submodels whose gravity the check did not keep (``OUT/crossview/gravity.json``)."""
    gravity = Path(out_dir) / "crossview" / "gravity.json"
    records = read_json_object(gravity)["submodels"] if gravity.exists() else []
    rejected = {r["submodel"] for r in records if not r["kept"]}
    return {stem for stem, (sub, _, _) in gravity_by_submodel(submodels).items() if sub not in rejected}


def _queries_digest(queries: Sequence[Query]) -> str:
    """What the hypotheses depend on of the queries: cameras, gravity, ground rows, measured heights."""
    digest = hashlib.sha1()
    for q in queries:
        k = None if q.intrinsics is None else asdict(q.intrinsics)
        digest.update(json.dumps([q.stem, q.intrinsics_source, k, q.gravity_pitch_roll_deg]).encode())
        if q.camera_height_m is not None:
            digest.update(json.dumps(q.camera_height_m).encode())
        if q.ground_rows_px is not None:
            digest.update(q.ground_rows_px.tobytes())
    return digest.hexdigest()


def default_executor(conf: CrossviewConfig, workers: int) -> Executor | None:
    """Where the images of ``conf``'s backend run unless told: ``workers`` processes of this machine
    (``satsfm.executor.worker_pool``, 0: one per CPU) for a backend that gains from them
    (``backends.runs_classical``), else this process (None); a negative count is refused either way."""
    pool = worker_pool(workers)
    return pool if runs_classical(conf) else None


def run(
    site_dir: str | Path,
    out_dir: str | Path,
    conf: CrossviewConfig | None = None,
    submodels: Sequence[Submodel] = (),
    reuse_from: str | Path | None = None,
    calibration: str | Path | None = None,
    executor: Executor | None = None,
    heights_m: Mapping[str, float] | None = None,
) -> HypothesisSet:
    """``submodels``: the site's SfM submodels, when built (see the module docstring). ``reuse_from``:
    another run folder of the site whose hypotheses are copied when they ran with the same settings.
    ``calibration``: the user's calibration file (``satsfm.camera.calibration``). ``executor``: where the
    images run (``satsfm.executor``; this process by default). ``heights_m``: images' measured heights
    above the ground by stem, m (``Query.camera_height_m``); the others take the backend's prior."""
    conf = (conf or CrossviewConfig()).validated()
    site = load_site(site_dir, require_rasters=conf.satellite_backend is not None)
    cv_dir = Path(out_dir) / "crossview"
    hyp_path = cv_dir / "hypotheses.json"
    queries = image_queries(site, submodels, calibration, heights_m)
    backend = make_backend(conf)
    # every setting the backend runs with, its defaults too (hypotheses of another version are not reused),
    # as JSON reads it back (tuples as lists)
    settings = json.loads(json.dumps({
        "site": str(site.root.resolve()), "crossview": conf.to_dict(), "backend": backend_settings(conf),
        "queries_sha1": _queries_digest(queries)}))  # fmt: skip
    for folder in (cv_dir, *([Path(reuse_from) / "crossview"] if reuse_from is not None else [])):
        if (folder / "hypotheses.json").exists() and (folder / "config.json").exists() \
                and read_json_object(folder / "config.json") == settings:  # fmt: skip
            if folder != cv_dir:
                (cv_dir / "gravity.json").unlink(missing_ok=True)  # an earlier run's; the copy brings its own
                shutil.copytree(folder, cv_dir, dirs_exist_ok=True)
            log.info("crossview: reusing %s", folder / "hypotheses.json")
            return read_hypotheses(hyp_path)
    config_path = cv_dir / "config.json"
    (cv_dir / "gravity.json").unlink(missing_ok=True)  # an earlier run's, written again below when checked
    started = time.perf_counter()
    fixes, notes = read_fixes(site.image_paths) if conf.with_gps else ({}, {})
    matched_again = 0  # images matched again without their submodel's gravity
    if backend is None:
        frame = site_frame([GeoRaster(p) for p in site.raster_paths]) if site.raster_paths else frame_of_fixes(fixes)
        log.info("crossview: backend %s: no cross-view matching, each image's EXIF GPS fix alone", conf.backend)
        images = gps_hypotheses(site.stems, fixes, notes, frame, conf.gps)
        where = f"{len(fixes)} of {len(images)} images with a GPS fix"
    else:
        cache = cv_dir / "satellite"
        if reuse_from is not None and (Path(reuse_from) / "crossview" / "satellite").is_dir():
            shutil.copytree(Path(reuse_from) / "crossview" / "satellite", cache, dirs_exist_ok=True)
        area = replace(search_area(site, conf), cache_dir=cache)
        _check_rasters(area)
        frame = area.frame
        with tqdm(total=len(queries), desc=f"crossview {conf.backend}", unit="img", leave=False,
                  disable=None) as bar:  # fmt: skip
            store = ImageStore(cv_dir / "images", settings, lambda stem: bar.update())
            images = backend.localize_all(queries, area, store, executor)
        if store.resumed:
            log.info("crossview: resumed: %d of %d images finished by an earlier run, %d redone", store.resumed,
                     len(queries), store.done)  # fmt: skip
        if conf.gravity.check and submodels and backend.searches_pitch:
            sources = {stem: sub for stem, (sub, _, _) in gravity_by_submodel(submodels).items()}
            checks = check_gravity(queries, sources, images, conf.gravity)
            images, matched_again = _without_rejected_gravity(queries, images, checks, backend, area, cv_dir,
                                                              settings, executor)  # fmt: skip
            write_json(cv_dir / "gravity.json", {"config": asdict(conf.gravity),
                                                 "submodels": [c.record() for c in checks]})  # fmt: skip
        if conf.with_gps:
            images = pooled(images, gps_hypotheses(site.stems, fixes, notes, frame, conf.gps))
        where = f"{len(area.cells)} cells in {len(area.rasters)} raster(s)" + (
            f", {len(fixes)} images with a GPS fix" if conf.with_gps else "")  # fmt: skip
    hyps = HypothesisSet(site.name, frame, conf.backend, images, settings["backend"])
    write_hypotheses(hyp_path, hyps)
    write_top1_submission(cv_dir / "submission" / site.name, hyps)
    write_json(config_path, settings)
    for kept in ("images", WITHOUT_GRAVITY):  # finished: the stage as a whole is reused from here on
        shutil.rmtree(cv_dir / kept, ignore_errors=True)
    sources = Counter(q.intrinsics_source for q in queries)
    log.info(
        "crossview %s: %d images (cameras: %s; %d with SfM gravity and %d matched again without theirs, %d with SfM "
        "ground), %s, top-%d each, %.1f s -> %s",
        conf.backend, len(images), ", ".join(f"{n} {src}" for src, n in sorted(sources.items())),
        sum(q.gravity_pitch_roll_deg is not None for q in queries) - matched_again, matched_again,
        sum(q.ground_rows_px is not None for q in queries),
        where, conf.top_k, time.perf_counter() - started, cv_dir,
    )  # fmt: skip
    return hyps
