"""A submodel's gravity is kept when its images' matched pitches settle on it, and given up, its images
matched again without it, when they scatter: the views of a flat textured plane with their submodel's
pitch right, and 2.5 deg off for all of them (a model tilted or bent as a whole)."""

import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from satsfm.crossview.backends import Query
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.gravity import GravityConfig, check_gravity
from satsfm.crossview.hypotheses import Hypothesis, ImageHypotheses
from satsfm.crossview.pipeline import run
from satsfm.io.wriva import WrivaIntrinsics
from satsfm.sfm.submodel import LevelledImage, Submodel

from .test_bev import _ground_image
from .test_classical import K, patches_plane

TRUE_PITCH_DEG = -6.0
POSES = [(-12.0, 8.0, 127.0), (6.0, -10.0, 20.0), (14.0, 12.0, 250.0), (-8.0, -14.0, 300.0), (0.0, 3.0, 75.0)]
"""East m, north m, heading deg of the views."""


@pytest.fixture(scope="module")
def plane_site(tmp_path_factory):
    """The plane of grass and paving patches with five views of it; the true east and north of each view
    by stem."""
    root, texture, px_from_xy, area = patches_plane(tmp_path_factory.mktemp("gravity"))
    (root / "ground").mkdir()
    truth = {}
    for k, (x, y, heading) in enumerate(POSES):
        rgb = _ground_image(texture, px_from_xy, (x, y), heading, TRUE_PITCH_DEG, 0.0, 1.6, K, (640, 480))
        cv2.imwrite(str(root / "ground" / f"g{k}.png"), cv2.cvtColor(np.clip(rgb, 0, 255).astype(np.uint8),
                                                                    cv2.COLOR_RGB2BGR))  # fmt: skip
        raster = area.rasters[0]
        lat, lon = raster.lat_lon_from_pixel(raster.width / 2 + x / 0.5, raster.height / 2 - y / 0.5)
        truth[f"g{k}"] = area.frame.enu_from_lla(lat, lon, 0.0)[:2]
    return root, truth


def _submodel(folder: Path, pitch_offset_deg: float) -> Submodel:
    """The views as one submodel whose gravity puts every pitch ``pitch_offset_deg`` off the truth (an
    empty COLMAP model beside it: no ground rows)."""
    folder.mkdir(parents=True)
    pycolmap.Reconstruction().write(str(folder))
    camera = {"model": "PINHOLE", "width": 640, "height": 480, "params": [K[0, 0], K[1, 1], K[0, 2] + 0.5,
                                                                          K[1, 2] + 0.5]}  # fmt: skip
    images = tuple(LevelledImage(f"g{k}.png", (x, y), 1.6, heading, 6.0, TRUE_PITCH_DEG + pitch_offset_deg, 0.0,
                                 camera) for k, (x, y, heading) in enumerate(POSES))  # fmt: skip
    return Submodel(0, folder, np.array([0.0, 0.0, 1.0]), np.eye(3), images, 0, 0.3)


def _top1_errors_m(out: Path, truth: dict) -> np.ndarray:
    images = json.loads((out / "crossview" / "hypotheses.json").read_text())["images"]
    return np.array([np.hypot(images[s]["hypotheses"][0]["east_m"] - e, images[s]["hypotheses"][0]["north_m"] - n)
                     for s, (e, n) in sorted(truth.items())])  # fmt: skip


def test_a_right_gravity_is_kept_and_one_off_for_every_view_is_given_up(plane_site, tmp_path):
    root, truth = plane_site
    right = run(root, tmp_path / "right", submodels=[_submodel(tmp_path / "m-right", 0.0)])
    record = json.loads((tmp_path / "right" / "crossview" / "gravity.json").read_text())["submodels"]
    assert record == [{"submodel": 0, "images": 5, "agreeing": 5, "kept": True}]
    assert all("not kept" not in im.status for im in right.images.values())
    assert _top1_errors_m(tmp_path / "right", truth).max() < 0.5

    tilted = _submodel(tmp_path / "m-tilted", 2.5)
    run(root, tmp_path / "kept", CrossviewConfig(gravity=GravityConfig(check=False)), submodels=[tilted])
    given_up = run(root, tmp_path / "given-up", submodels=[tilted])
    record = json.loads((tmp_path / "given-up" / "crossview" / "gravity.json").read_text())["submodels"]
    assert record[0]["kept"] is False and record[0]["agreeing"] < 3
    assert all(im.status.startswith("SfM gravity of submodel 0 not kept") for im in given_up.images.values())
    assert not (tmp_path / "given-up" / "crossview" / "images-without-gravity").exists()
    kept_m, given_up_m = _top1_errors_m(tmp_path / "kept", truth), _top1_errors_m(tmp_path / "given-up", truth)
    print(f"top-1 errors, the 2.5 deg gravity kept: {np.round(kept_m, 2)} m; given up: {np.round(given_up_m, 2)} m")
    assert given_up_m.max() < 0.5 < np.median(kept_m)


def test_a_submodel_keeps_its_gravity_while_half_its_images_settle_on_it():
    """Counting: settled within 0.25 deg (up to rounding); at least half of three or more images; fewer
    images than ``min_images`` keep theirs whatever they settle on."""
    k = WrivaIntrinsics(457.0, 457.0, 319.5, 239.5, 640, 480)
    queries = [Query(f"i{n}", Path(f"i{n}.jpg"), k, "sfm", (-6.0, 0.0)) for n in range(6)]
    pitches = [-6.0, -5.75, -6.25, -5.0, -7.0, -6.5]  # the first three settle
    results = {q.stem: ImageHypotheses(q.stem, (Hypothesis(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, "", "classical"),), p)
               for q, p in zip(queries, pitches, strict=True)}  # fmt: skip
    checks = check_gravity(queries, {f"i{n}": n // 4 for n in range(6)}, results, GravityConfig())
    assert [(c.submodel, c.stems, c.agreeing, c.kept) for c in checks] == [
        (0, ("i0", "i1", "i2", "i3"), 3, True), (1, ("i4", "i5"), 0, True)]  # fmt: skip
    strict = check_gravity(queries, {q.stem: 0 for q in queries}, results, GravityConfig(min_agreeing_fraction=0.6))
    assert [(c.agreeing, c.kept) for c in strict] == [(3, False)]
