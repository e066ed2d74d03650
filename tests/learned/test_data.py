"""What the retriever sees: the ENU satellite image, BEVs and training samples of a posed synthetic site."""

import dataclasses
import json
import shutil

import cv2
import numpy as np
import pytest

from satsfm.crossview.bev import overhead_to_bev
from satsfm.errors import SatsfmError
from satsfm.io.site import load_site
from satsfm.learned.config import TrainConfig
from satsfm.learned.data import bev_grid, bev_of
from satsfm.learned.samples import TrainingSite, undistorted_bgr

STILL = dataclasses.replace(TrainConfig(), crop_jitter_m=0.0, pitch_jitter_deg=0.0, roll_jitter_deg=0.0,
                            height_jitter_m=0.0)  # fmt: skip


def _ncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    a, b = a[mask] - a[mask].mean(), b[mask] - b[mask].mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


@pytest.fixture(scope="module")
def training_site(campus_walk):
    return TrainingSite(campus_walk, TrainConfig().model)


def test_crop_at_the_true_pose_holds_the_camera_ground_point(training_site):
    """The sample's target maps back to the camera's ground point (to a millimetre, jitter off), and the
    satellite seen from there at the true heading matches the image's BEV (projected from the camera's
    true height, which the synthetic truth holds) better than 10 m or 90 deg off."""
    site, model = training_site, training_site.model
    rng = np.random.default_rng(0)
    grid = bev_grid(model)
    ground_alt_m = json.loads((site.area.site_root / "site.json").read_text())["ground_alt_m"]
    reference = load_site(site.area.site_root).reference_extrinsics()
    gray_sat = cv2.cvtColor(site.satellite.rgb, cv2.COLOR_RGB2GRAY)
    wins = 0
    for index, image in enumerate(site.images):
        sample = site.sample(index, STILL, rng)
        size = sample.satellite.shape[0]
        col, row = site.satellite.px_from_enu(image.east_m, image.north_m)
        col0, row0 = round(col) - size // 2, round(row) - size // 2
        east, north = site.satellite.enu_from_px(col0 + 4 * sample.col_feature + 1.5,
                                                 row0 + 4 * sample.row_feature + 1.5)  # fmt: skip
        assert abs(east - image.east_m) < 1e-3 and abs(north - image.north_m) < 1e-3
        assert sample.heading_deg == image.heading_deg
        image_bgr, K = undistorted_bgr(image.path, image.intrinsics)
        height_m = reference[image.stem].alt_m - ground_alt_m
        bev, bev_valid = bev_of(image_bgr, K, image.pitch_deg, image.roll_deg, height_m, model)
        gray_bev = cv2.cvtColor(bev, cv2.COLOR_RGB2GRAY)
        seen = [
            overhead_to_bev(
                gray_sat,
                site.satellite.px_from_enu_affine,
                (image.east_m + dx, image.north_m),
                image.heading_deg + turn,
                grid,
            )
            for dx, turn in ((0.0, 0.0), (10.0, 0.0), (0.0, 90.0))
        ]
        true, shifted, turned = (_ncc(gray_bev, s, bev_valid) for s in seen)
        wins += true > max(shifted, turned)
    assert wins >= 0.8 * len(site.images)


def test_satellite_crops_are_whole_feature_pixels_and_zero_outside(training_site):
    sample = training_site.sample(0, STILL, np.random.default_rng(0))
    size = round(STILL.crop_m / training_site.model.resolution_m)  # 64 m at 0.5 m: 32 feature pixels of 4
    assert size % 4 == 0 and sample.satellite.shape == (size, size, 3) and sample.satellite_valid.shape == (size, size)
    assert sample.bev.shape == (64, 64, 3) and sample.bev_valid.any()
    image = training_site.images[0]
    image_bgr, K = undistorted_bgr(image.path, image.intrinsics)
    no_mask = dataclasses.replace(training_site.model, ground_mask=False)
    _, in_view = bev_of(image_bgr, K, image.pitch_deg, image.roll_deg, no_mask.camera_height_m, no_mask)
    assert 0.2 < in_view.mean() < 0.9 and not (sample.bev_valid & ~in_view).any()  # the ground mask only removes
    rgb, valid = training_site.satellite.crop(-100, -100, 128)
    assert not valid[:100, :100].any() and not rgb[:100, :100].any() and valid[110:, 110:].all()


def test_a_site_without_reference_is_refused_for_training(campus_walk, tmp_path):
    site = tmp_path / "no-reference"
    shutil.copytree(campus_walk, site, ignore=shutil.ignore_patterns("reference", "site.json"))
    with pytest.raises(SatsfmError, match="no reference/: training needs posed images"):
        TrainingSite(site, TrainConfig().model)


def test_a_held_out_synthetic_site_is_refused_for_training(campus_walk, tmp_path):
    site = tmp_path / "held-out"
    shutil.copytree(campus_walk, site)
    record = json.loads((site / "site.json").read_text())
    (site / "site.json").write_text(json.dumps({**record, "seed": 9003}))
    with pytest.raises(SatsfmError, match="held-out synthetic site"):
        TrainingSite(site, TrainConfig().model)
