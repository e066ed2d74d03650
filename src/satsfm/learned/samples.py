"""Training samples of posed sites, torch-free: the one place of the learned models that reads a site's
truth, ``reference/`` (each image's pose and camera: the labels) and ``site.json`` (to refuse a held-out
synthetic site), for training and for the score calibration (``satsfm.learned.calibrate``). Frames as
``satsfm.learned.data``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from satsfm.crossview.bev import read_bgr, undistorted
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.pipeline import search_area
from satsfm.errors import SatsfmError
from satsfm.geo.enu import LocalEnu
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.io.jsonfile import read_json_object
from satsfm.io.site import Site, load_site
from satsfm.io.wriva import WrivaIntrinsics, read_metadata
from satsfm.learned.config import RetrievalModelConfig, TrainConfig
from satsfm.learned.data import bev_of, enu_image
from satsfm.synthetic.config import HELDOUT_SEEDS


def undistorted_bgr(path, intrinsics: WrivaIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """An image as read (uint8 BGR ``(H, W, 3)``), undistorted, and its pinhole K; a one-line error when it
    cannot be read."""
    image = read_bgr(path)
    if image is None:
        raise SatsfmError(f"cannot read image {path}")
    return undistorted(image, intrinsics)


@dataclass(frozen=True)
class PosedImage:
    """A training image and its label: where it stands (site ENU, m) and how it looks (deg)."""

    stem: str
    path: object
    intrinsics: WrivaIntrinsics
    east_m: float
    north_m: float
    heading_deg: float
    pitch_deg: float
    roll_deg: float


@dataclass(frozen=True)
class Sample:
    """One training sample: a jittered BEV, a satellite crop near the camera, and where the camera is
    in the crop (feature pixels: 4 image pixels) and which way it looks."""

    bev: np.ndarray  # (rows, cols, 3)
    bev_valid: np.ndarray  # (rows, cols)
    satellite: np.ndarray  # (size, size, 3)
    satellite_valid: np.ndarray  # (size, size)
    col_feature: float
    row_feature: float
    heading_deg: float


def posed_site(site_dir) -> Site:
    """A site to learn from: one with ``reference/`` (its labels) that is not a held-out synthetic site;
    a one-line error otherwise."""
    site = load_site(site_dir, require_rasters=True)
    if not site.reference_paths:
        raise SatsfmError(f"site {site.root} has no reference/: training needs posed images (its labels)")
    record = site.root / "site.json"
    if record.exists() and read_json_object(record).get("seed") in HELDOUT_SEEDS:
        raise SatsfmError(f"site {site.root} is a held-out synthetic site: it measures, it is never trained on")
    return site


def posed_images(site: Site, frame: LocalEnu) -> list[PosedImage]:
    """The site's images with a full reference pose and intrinsics, placed in ``frame``; a one-line error
    when none has."""
    images = []
    for path in site.image_paths:
        ref = site.reference_paths.get(path.stem)
        meta = read_metadata(ref) if ref is not None else None
        ext = None if meta is None else meta.extrinsics
        if meta is None or ext is None or not ext.has_orientation or meta.intrinsics is None:
            continue
        east, north, _ = frame.enu_from_lla(ext.lat_deg, ext.lon_deg, 0.0)
        heading, pitch, roll = heading_pitch_roll_from_cam_from_enu(ext.cam_from_enu())
        images.append(PosedImage(path.stem, path, meta.intrinsics, float(east), float(north), heading, pitch, roll))
    if not images:
        raise SatsfmError(f"site {site.root}: no image with a full reference pose and intrinsics")
    return images


class TrainingSite:
    """A posed site (its ``reference/`` the labels): its search area, ENU satellite image and images."""

    def __init__(self, site_dir, model: RetrievalModelConfig, max_images: int = 0) -> None:
        site = posed_site(site_dir)
        self.name = site.name
        self.area = search_area(site, CrossviewConfig())
        self.satellite = enu_image(self.area, model.resolution_m)
        self.model = model
        images = posed_images(site, self.area.frame)
        self.images = images[:max_images] if max_images else images

    def sample(self, index: int, conf: TrainConfig, rng: np.random.Generator) -> Sample:
        """Image ``index``'s BEV with jittered pitch, roll and height, in a crop whose centre is jittered."""
        image = self.images[index]
        image_bgr, K = undistorted_bgr(image.path, image.intrinsics)
        pitch = image.pitch_deg + rng.uniform(-conf.pitch_jitter_deg, conf.pitch_jitter_deg)
        roll = image.roll_deg + rng.uniform(-conf.roll_jitter_deg, conf.roll_jitter_deg)
        height = self.model.camera_height_m + rng.uniform(-conf.height_jitter_m, conf.height_jitter_m)
        bev, bev_valid = bev_of(image_bgr, K, pitch, roll, height, self.model)
        size = 4 * int(round(conf.crop_m / self.model.feature_resolution_m))
        col, row = self.satellite.px_from_enu(image.east_m, image.north_m)
        offset = rng.uniform(-conf.crop_jitter_m, conf.crop_jitter_m, 2) / self.model.resolution_m
        col0, row0 = int(round(col + offset[0])) - size // 2, int(round(row + offset[1])) - size // 2
        satellite, satellite_valid = self.satellite.crop(col0, row0, size)
        # feature pixel j covers image pixels 4j .. 4j+3, its centre at 4j + 1.5
        return Sample(bev, bev_valid, satellite, satellite_valid, (col - col0 - 1.5) / 4, (row - row0 - 1.5) / 4,
                      image.heading_deg)  # fmt: skip
