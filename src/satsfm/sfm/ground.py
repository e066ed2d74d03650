"""Where each image's ground ends, from the SfM points it observes (the cross-view matcher's ground mask).

A 3-D point standing clearly above the ground (a facade, a wall, a tree) hides the ground behind it;
its foot, the point dropped along the model's up onto the ground, is where that surface meets the
ground, and projected into the image it bounds the ground from above in its column. So per image and
column, the lowest projected foot (within ``window_px`` columns) is the row below which the image sees
ground; a column without feet has no evidence (NaN).

The ground height comes from the points themselves, with no metric scale: the lowest points
(``ground_percentile``) lie on or near the ground, wherever the ground is textured or facades reach it,
and a point counts as standing above it when it lies more than ``above_fraction`` of the way from there
up to the cameras (about 0.5 m for a camera 1.6 m up). Points seen by fewer than ``min_track_length``
images are left out (a lone mistriangulated point would cut a column's ground).

Measurements: docs/experiments.md.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pycolmap

from satsfm.sfm.submodel import Submodel, has_trusted_up


def ground_rows_px(sub: Submodel, *, window_px: int = 6, min_track_length: int = 3, ground_percentile: float = 1.0,
                   above_fraction: float = 0.3) -> dict[str, np.ndarray]:  # fmt: skip
    """Per image stem of ``sub``, ``(width,)`` float rows (pixel-centre indices of the undistorted image,
    NaN where no evidence): the image sees ground below that row in that column (module docstring)."""
    rec = pycolmap.Reconstruction(sub.path)
    up = sub.up_model / np.linalg.norm(sub.up_model)
    point_ids = np.array([i for i, p in rec.points3D.items() if p.track.length() >= min_track_length], np.int64)
    if len(point_ids) == 0:
        return {}
    xyz = np.array([rec.points3D[int(i)].xyz for i in point_ids])
    height = xyz @ up
    camera_height = float(np.median([im.projection_center() @ up for im in rec.images.values()]))
    ground = float(np.percentile(height, ground_percentile))
    if ground >= camera_height:
        return {}
    standing = height > ground + above_fraction * (camera_height - ground)
    feet = xyz - (height - ground)[:, None] * up
    foot_of = {int(i): k for k, i in enumerate(point_ids) if standing[k]}
    rows = {}
    for image in rec.images.values():
        camera = rec.cameras[image.camera_id]
        seen = [foot_of[p.point3D_id] for p in image.points2D if p.has_point3D() and p.point3D_id in foot_of]
        rows[Path(image.name).stem] = _lowest_foot_per_column(image, camera, feet[seen], window_px)
    return rows


def _lowest_foot_per_column(image: pycolmap.Image, camera: pycolmap.Camera, feet_model: np.ndarray,
                            window_px: int) -> np.ndarray:  # fmt: skip
    bound = np.full(camera.width, np.nan)
    if len(feet_model) == 0:
        return bound
    cam_from_model = image.cam_from_world()
    feet_cam = feet_model @ cam_from_model.rotation.matrix().T + cam_from_model.translation
    feet_cam = feet_cam[feet_cam[:, 2] > 1e-9]
    if len(feet_cam) == 0:
        return bound
    # in the undistorted image (the camera's pinhole part), as the cross-view matcher sees it; COLMAP's pixel
    # corners -> pixel-centre indices
    uv = (feet_cam[:, :2] / feet_cam[:, 2:]) @ camera.calibration_matrix()[:2, :2].T
    uv += camera.calibration_matrix()[:2, 2] - 0.5
    cols = np.round(uv[:, 0]).astype(np.int64)[:, None] + np.arange(-window_px, window_px + 1)[None, :]
    rows = np.broadcast_to(np.clip(uv[:, 1], -1.0, camera.height)[:, None], cols.shape)
    inside = (cols >= 0) & (cols < camera.width)
    lowest = np.full(camera.width, -np.inf)
    np.maximum.at(lowest, cols[inside], rows[inside])
    return np.where(np.isfinite(lowest), lowest, np.nan)


def ground_rows_of_submodels(submodels: Iterable[Submodel]) -> dict[str, np.ndarray]:
    """``ground_rows_px`` of every image, from the first submodel holding it, over the submodels with a
    trusted up (``satsfm.sfm.submodel.has_trusted_up``, as for gravity)."""
    rows: dict[str, np.ndarray] = {}
    for sub in submodels:
        if has_trusted_up(sub):
            for stem, bound in ground_rows_px(sub).items():
                rows.setdefault(stem, bound)
    return rows
