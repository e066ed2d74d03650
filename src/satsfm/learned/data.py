"""What the learned retriever sees, torch-free: the satellite rasters as one north-up image of the search
area in the site's ENU frame, ground images as BEVs (``crossview.bev``'s ground-plane projection), and
training samples of posed sites.

ENU image frame: pixel ``(col, row)``'s centre lies at ``east = east_min_m + (col + 0.5) * resolution_m``,
``north = north_max_m - (row + 0.5) * resolution_m``; headings are true azimuths (clockwise from north).
Only ``TrainingSite`` reads a site's ``reference/`` (the labels of training) and ``site.json`` (refusing a
held-out site).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from satsfm.crossview.backends import SearchArea
from satsfm.crossview.bev import BevGrid, ground_mask, ground_to_bev
from satsfm.crossview.classical.satellite import affine_px_from_enu
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.pipeline import search_area
from satsfm.errors import SatsfmError
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.io.jsonfile import read_json_object
from satsfm.io.site import load_site
from satsfm.io.wriva import WrivaIntrinsics, read_metadata
from satsfm.learned.config import RetrievalModelConfig, TrainConfig
from satsfm.synthetic.config import HELDOUT_SEEDS


@dataclass(frozen=True)
class EnuImage:
    """The search area's satellite pixels on a north-up ENU grid (module docstring): RGB in [0, 1]
    ``(H, W, 3)`` float32 and where a raster holds data ``(H, W)`` bool."""

    rgb: np.ndarray
    valid: np.ndarray
    east_min_m: float
    north_max_m: float
    resolution_m: float

    @property
    def px_from_enu_affine(self) -> np.ndarray:
        """The 2x3 map from (east, north) to (col, row), pixel centres at integers."""
        res = self.resolution_m
        return np.array([[1 / res, 0.0, -self.east_min_m / res - 0.5], [0.0, -1 / res, self.north_max_m / res - 0.5]])

    def px_from_enu(self, east_m: float, north_m: float) -> tuple[float, float]:
        """(col, row) of a point."""
        col, row = self.px_from_enu_affine @ [east_m, north_m, 1.0]
        return float(col), float(row)

    def enu_from_px(self, col: float, row: float) -> tuple[float, float]:
        return (self.east_min_m + (col + 0.5) * self.resolution_m,
                self.north_max_m - (row + 0.5) * self.resolution_m)  # fmt: skip

    def crop(self, col0: int, row0: int, size: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``size`` x ``size`` pixels from ``(col0, row0)`` (top-left), zero and invalid outside."""
        rgb = np.zeros((size, size, 3), np.float32)
        valid = np.zeros((size, size), bool)
        h, w = self.valid.shape
        r0, r1, c0, c1 = max(row0, 0), min(row0 + size, h), max(col0, 0), min(col0 + size, w)
        if r1 > r0 and c1 > c0:
            rgb[r0 - row0 : r1 - row0, c0 - col0 : c1 - col0] = self.rgb[r0:r1, c0:c1]
            valid[r0 - row0 : r1 - row0, c0 - col0 : c1 - col0] = self.valid[r0:r1, c0:c1]
        return rgb, valid


def enu_image(area: SearchArea, resolution_m: float) -> EnuImage:
    """The area's rasters resampled onto one ENU grid over its cells (later rasters fill where earlier
    ones hold no data)."""
    east_min, east_max, north_min, north_max = area.bounds_enu_m
    width = int(np.ceil((east_max - east_min) / resolution_m))
    height = int(np.ceil((north_max - north_min) / resolution_m))
    # ENU of the grid's pixel centres from (col, row): the inverse map warpAffine samples through
    enu_from_grid = np.array([[resolution_m, 0.0, east_min + 0.5 * resolution_m],
                              [0.0, -resolution_m, north_max - 0.5 * resolution_m], [0.0, 0.0, 1.0]])  # fmt: skip
    rgb = np.zeros((height, width, 3), np.float32)
    valid = np.zeros((height, width), bool)
    for raster in area.rasters:
        px_from_grid = affine_px_from_enu(raster, area, 1.0) @ enu_from_grid
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        rgb_raster = raster.read_rgb().astype(np.float32) / 255.0
        pixels = cv2.warpAffine(rgb_raster, px_from_grid, (width, height), flags=flags)
        inside = cv2.warpAffine(np.ones((raster.height, raster.width), np.float32), px_from_grid, (width, height),
                                flags=flags) > 0.999  # fmt: skip
        fill = inside & ~valid
        rgb[fill], valid[fill] = pixels[fill], True
    return EnuImage(rgb, valid, float(east_min), float(north_max), resolution_m)


def bev_grid(conf: RetrievalModelConfig) -> BevGrid:
    return BevGrid(conf.bev_half_width_m, conf.bev_near_m, conf.bev_far_m, conf.resolution_m)


def undistorted_bgr(path, intrinsics: WrivaIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """An image as read (uint8 BGR ``(H, W, 3)``), undistorted, and its pinhole K; a one-line error when it
    cannot be read."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if image is None:
        raise SatsfmError(f"cannot read image {path}")
    height, width = image.shape[:2]
    k = intrinsics.scaled_to(width, height) if intrinsics.width and intrinsics.height else intrinsics
    if k.has_distortion:
        image = cv2.undistort(image, k.camera_matrix, k.opencv_distortion())
    return image, k.camera_matrix


def bev_of(image_bgr: np.ndarray, K: np.ndarray, pitch_deg: float, roll_deg: float, height_m: float,
           conf: RetrievalModelConfig) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The undistorted ground image's BEV, RGB in [0, 1] ``(rows, cols, 3)``, and where it sees the ground
    plane ``(rows, cols)`` (``crossview.bev`` frame: far rows first, the camera's right to the right):
    inside the image and, with ``conf.ground_mask``, on pixels that look like ground (``bev.ground_mask``)."""
    rgb = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
    grid = bev_grid(conf)
    bev, valid = ground_to_bev(rgb, K, pitch_deg, roll_deg, height_m, grid, supersample=2)
    if conf.ground_mask:
        ground = ground_mask(image_bgr, K, pitch_deg, roll_deg).astype(np.float32)
        on_ground, _ = ground_to_bev(ground, K, pitch_deg, roll_deg, height_m, grid, supersample=2)
        valid &= on_ground > 0.5
    return bev.astype(np.float32), valid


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


class TrainingSite:
    """A posed site (its ``reference/`` the labels): its search area, ENU satellite image and images."""

    def __init__(self, site_dir, model: RetrievalModelConfig, max_images: int = 0) -> None:
        site = load_site(site_dir, require_rasters=True)
        if not site.reference_paths:
            raise SatsfmError(f"site {site.root} has no reference/: training needs posed images (its labels)")
        record = site.root / "site.json"
        if record.exists() and read_json_object(record).get("seed") in HELDOUT_SEEDS:
            raise SatsfmError(f"site {site.root} is a held-out synthetic site: it measures, it is never trained on")
        self.name = site.name
        self.area = search_area(site, CrossviewConfig())
        self.satellite = enu_image(self.area, model.resolution_m)
        self.model = model
        images = []
        for path in site.image_paths:
            ref = site.reference_paths.get(path.stem)
            meta = read_metadata(ref) if ref is not None else None
            ext = None if meta is None else meta.extrinsics
            if meta is None or ext is None or not ext.has_orientation or meta.intrinsics is None:
                continue
            east, north, _ = self.area.frame.enu_from_lla(ext.lat_deg, ext.lon_deg, 0.0)
            heading, pitch, roll = heading_pitch_roll_from_cam_from_enu(ext.cam_from_enu())
            images.append(PosedImage(path.stem, path, meta.intrinsics, float(east), float(north), heading, pitch, roll))
        if not images:
            raise SatsfmError(f"site {site.root}: no image with a full reference pose and intrinsics")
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
