"""What the learned retriever sees, torch-free, at inference and in training alike: the satellite rasters
as one north-up image of the search area in the site's ENU frame, and ground images as BEVs
(``crossview.bev``'s ground-plane projection). Nothing here reads a site's truth; the training samples
(``satsfm.learned.samples``) do.

ENU image frame: pixel ``(col, row)``'s centre lies at ``east = east_min_m + (col + 0.5) * resolution_m``,
``north = north_max_m - (row + 0.5) * resolution_m``; headings are true azimuths (clockwise from north).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from satsfm.crossview.backends import SearchArea
from satsfm.crossview.bev import BevGrid, ground_mask, ground_to_bev
from satsfm.crossview.classical.satellite import affine_px_from_enu
from satsfm.learned.config import RetrievalModelConfig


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
