"""Bird's-eye views: inverse perspective mapping of a ground image onto the ground plane, and the
matching crop of an overhead image, on the same grid.

BEV frame: the camera's ground point at the origin, ``x`` to the camera's right, ``y`` forward along
its horizontal heading, metres. Grid rows run from far (row 0) to near, columns from left to right,
so a BEV image looks like the ortho rotated to put the camera's heading up.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll


@dataclass(frozen=True)
class BevGrid:
    """The ground area a BEV covers, in metres ahead of and beside the camera."""

    half_width_m: float = 10.0
    near_m: float = 4.0
    far_m: float = 24.0
    resolution_m: float = 0.25

    @property
    def shape(self) -> tuple[int, int]:
        return (int(round((self.far_m - self.near_m) / self.resolution_m)),
                int(round(2 * self.half_width_m / self.resolution_m)))  # fmt: skip

    def cell_xy(self) -> np.ndarray:
        """Cell centres ``(rows, cols, 2)`` as (right, forward) metres."""
        rows, cols = self.shape
        x = -self.half_width_m + (np.arange(cols) + 0.5) * self.resolution_m
        y = self.far_m - (np.arange(rows) + 0.5) * self.resolution_m
        return np.stack(np.meshgrid(x, y), -1)


def ground_to_bev(
    image: np.ndarray,
    K: np.ndarray,
    pitch_deg: float,
    roll_deg: float,
    camera_height_m: float,
    grid: BevGrid,
    supersample: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Warp a ground image onto the ground plane (inverse perspective mapping).

    Shape: ``image`` (H, W[, C]); returns the BEV (rows, cols[, C]) float32 and a bool mask of cells
    that project inside the image. The image is sampled on a ``supersample`` times finer grid and
    area-reduced, so distant rows are not aliased.
    """
    fine = BevGrid(grid.half_width_m, grid.near_m, grid.far_m, grid.resolution_m / supersample)
    xy = fine.cell_xy()
    cam_from_level = cam_from_enu_from_heading_pitch_roll(0.0, pitch_deg, roll_deg)
    ground = np.stack([xy[..., 0], xy[..., 1], np.full(xy.shape[:2], -camera_height_m)], -1)
    cam = ground @ cam_from_level.T
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * cam[..., 0] / z + K[0, 2]
        v = K[1, 1] * cam[..., 1] / z + K[1, 2]
    h, w = image.shape[:2]
    valid = (z > 0.1) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u, v = np.where(valid, u, -1.0).astype(np.float32), np.where(valid, v, -1.0).astype(np.float32)
    warped = cv2.remap(image.astype(np.float32), u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    rows, cols = grid.shape
    bev = cv2.resize(warped, (cols, rows), interpolation=cv2.INTER_AREA)
    coverage = cv2.resize(valid.astype(np.float32), (cols, rows), interpolation=cv2.INTER_AREA)
    return bev, coverage > 0.999


def overhead_to_bev(
    overhead: np.ndarray, px_from_xy: np.ndarray, camera_xy: tuple[float, float], heading_deg: float, grid: BevGrid
) -> np.ndarray:
    """The crop of an overhead image seen by a camera at ``camera_xy`` facing ``heading_deg``.

    ``px_from_xy`` is the 2x3 affine map from the overhead image's metric frame (x east, y north) to its
    pixel coordinates (pixel centres at integers); ``heading_deg`` is clockwise from that frame's north.
    """
    xy = grid.cell_xy()
    h = np.radians(heading_deg)
    right, forward = np.array([np.cos(h), -np.sin(h)]), np.array([np.sin(h), np.cos(h)])
    world = np.asarray(camera_xy) + xy[..., :1] * right + xy[..., 1:] * forward
    col = px_from_xy[0, 0] * world[..., 0] + px_from_xy[0, 1] * world[..., 1] + px_from_xy[0, 2]
    row = px_from_xy[1, 0] * world[..., 0] + px_from_xy[1, 1] * world[..., 1] + px_from_xy[1, 2]
    return cv2.remap(overhead.astype(np.float32), col.astype(np.float32), row.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REFLECT)  # fmt: skip


def ground_mask(image_bgr: np.ndarray, *, seed_fraction: float = 0.15, bins: int = 16,
                min_probability: float = 0.01, work_width: int = 160) -> np.ndarray:  # fmt: skip
    """Training-free guess of which pixels see the ground: colours like those of the bottom rows (ground
    close to an upright camera), connected to the bottom edge.

    On a reduced copy: a ``bins``^3 Lab colour histogram of the bottom ``seed_fraction`` of the rows, each
    pixel's colour probability under it, pixels above ``min_probability`` opened by 3x3, the components
    touching the bottom row kept and closed by 5x5. Measured on 12 synthetic campus views against the
    renderer's ground: precision median 0.96 (10th percentile 0.68), recall median 0.81. Returns bool (H, W).
    """
    h, w = image_bgr.shape[:2]
    work_height = max(8, round(work_width * h / w))
    small = cv2.resize(image_bgr, (work_width, work_height), interpolation=cv2.INTER_AREA)
    lab = cv2.cvtColor(small, cv2.COLOR_BGR2LAB).astype(np.int64)
    index = (lab * bins) // 256
    flat = (index[..., 0] * bins + index[..., 1]) * bins + index[..., 2]
    seed = flat[int(work_height * (1.0 - seed_fraction)) :]
    histogram = np.bincount(seed.ravel(), minlength=bins**3) / seed.size
    candidate = (histogram[flat] > min_probability).astype(np.uint8)
    candidate = cv2.morphologyEx(candidate, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    _, components = cv2.connectedComponents(candidate)
    touching = np.setdiff1d(np.unique(components[-1]), [0])
    mask = cv2.morphologyEx(np.isin(components, touching).astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    return cv2.resize(mask, (w, h), interpolation=cv2.INTER_NEAREST) > 0


def masked_ncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """Normalized cross-correlation of two equally shaped gray images over the cells where ``mask`` holds."""
    x, y = a[mask].astype(np.float64), b[mask].astype(np.float64)
    if x.size < 2:
        return float("nan")
    x, y = x - x.mean(), y - y.mean()
    denom = np.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / denom) if denom > 0 else float("nan")
