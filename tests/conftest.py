"""Shared fixtures: small GeoTIFFs and site folders written with the real libraries."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from satsfm.geo import raster


def write_geotiff(
    path: Path,
    data: np.ndarray,
    *,
    crs: str | None,
    origin_xy: tuple[float, float],
    pixel_size: float,
    colorinterp: tuple[str, ...] | None = None,
) -> Path:
    """Write ``data`` ``(bands, H, W)`` as a north-up GeoTIFF with its top-left corner at ``origin_xy``.

    ``crs=None`` writes a raster without any georeferencing (a broken input), which the library's
    writer refuses to do.
    """
    if crs is not None:
        return raster.write_geotiff(path, np.moveaxis(data, 0, -1), crs=crs, top_left_xy=origin_xy,
                                    pixel_size=pixel_size, colorinterp=colorinterp)  # fmt: skip
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning

    bands, height, width = data.shape
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NotGeoreferencedWarning)
        with rasterio.open(path, "w", driver="GTiff", width=width, height=height, count=bands, dtype=data.dtype) as ds:
            ds.write(data)
    return path


@pytest.fixture
def geotiff_factory(tmp_path: Path) -> Callable[..., Path]:
    counter = iter(range(10**6))

    def make(data: np.ndarray, **kwargs) -> Path:
        return write_geotiff(tmp_path / "rasters" / f"r{next(counter)}.tif", data, **kwargs)

    return make


def write_site(
    root: Path,
    references: dict[str, dict],
    *,
    image_dir: str = "ground",
    reference_beside_image: bool = False,
    image_suffix: str = ".png",
) -> Path:
    """A site folder with one tiny real image per stem and the given reference JSON objects."""
    import json

    import cv2

    (root / image_dir).mkdir(parents=True, exist_ok=True)
    for stem, meta in references.items():
        image_path = root / image_dir / f"{stem}{image_suffix}"
        cv2.imwrite(str(image_path), np.full((6, 8, 3), 128, np.uint8))
        if meta is not None:
            ref_path = (
                image_path.with_suffix(".json") if reference_beside_image else root / "reference" / f"{stem}.json"
            )
            ref_path.parent.mkdir(parents=True, exist_ok=True)
            ref_path.write_text(json.dumps(meta))
    return root


FIRST_COLLECTION = {"cameras": 1, "pitch_deg": -6.0, "pitch_jitter_deg": 2.0, "camera_height_jitter_m": 0.0}
"""The generator's first collection (one 70 deg pinhole at -6 +- 2 deg of pitch and 1.6 m, EXIF written), on
which the acceptance of the SfM and matcher issues was set; the default several-device collection's figures
are the held-out suite's (benchmarks/heldout.py) and docs/experiments.md's."""


def undistorted(image: np.ndarray, camera) -> np.ndarray:
    """``image`` as the pinhole part of a synthetic ``camera`` (``satsfm.synthetic.render.Camera``) sees it:
    undistorted, as the cross-view matcher works (nearest neighbour, so masks stay masks)."""
    import cv2

    if not (camera.k1 or camera.k2):
        return image
    K = camera.camera_matrix
    maps = cv2.initUndistortRectifyMap(K, camera.distortion, None, K, (camera.width, camera.height), cv2.CV_32FC1)
    return cv2.remap(image, *maps, cv2.INTER_NEAREST)


@pytest.fixture(scope="session")
def campus_walk(tmp_path_factory):
    """A synthetic site: 14 images along 20% of the campus loop (about 2.4 m apart)."""
    from satsfm.synthetic.config import SynthConfig
    from satsfm.synthetic.generate import synthesize_site

    conf = SynthConfig(scenario="campus", n_images=14, loop_fraction=0.2, half_extent_m=60.0, seed=11)
    return synthesize_site(conf, tmp_path_factory.mktemp("sfm") / "synth-campus-walk")


@pytest.fixture(scope="session")
def one_camera_walk(tmp_path_factory):
    """The campus walk's path taken by the generator's first collection: one 70 deg pinhole camera at
    -6 +- 2 deg of pitch and 1.6 m, for tests that isolate one mechanism of the matcher from what the
    several devices of the default collection add (their fields of view, heights and pitches)."""
    from satsfm.synthetic.config import SynthConfig
    from satsfm.synthetic.generate import synthesize_site

    conf = SynthConfig(scenario="campus", n_images=14, loop_fraction=0.2, half_extent_m=60.0, seed=11,
                       **FIRST_COLLECTION)  # fmt: skip
    return synthesize_site(conf, tmp_path_factory.mktemp("walk") / "synth-campus-walk-one-camera")


@pytest.fixture(scope="session")
def walk_run(campus_walk, tmp_path_factory):
    """``sfm.run`` on the campus walk (8 retrieval neighbours), once for every test that needs it: result and
    run folder."""
    from satsfm import sfm

    out = tmp_path_factory.mktemp("walk-run")
    return sfm.run(campus_walk, out, sfm.SfmConfig(num_neighbors=8)), out
