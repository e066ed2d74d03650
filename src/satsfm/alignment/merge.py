"""Merge aligned submodels (or parts of them) into one COLMAP model in the site's ENU frame.

Each part brings its images, moved by its similarity ``enu = s R x + t``, with their cameras (new ids),
and the 3-D points whose whole track lies in the part (a point seen across a split is left out: its
two halves disagree about where it is). An image two overlapping submodels hold is taken once, from the
first part that places it (as the submission takes its pose); the later part's points that it sees are
left out. Point errors are recomputed at the end.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pycolmap


@dataclass(frozen=True)
class PlacedPart:
    """Image names of one submodel that share one similarity to ENU."""

    rec: pycolmap.Reconstruction
    names: frozenset[str]
    scale: float
    rotation: np.ndarray  # 3x3, ENU from model
    translation: np.ndarray  # (3,)

    def place(self, image: pycolmap.Image) -> tuple[np.ndarray, np.ndarray]:
        """One of the part's images in ENU: its camera centre and its ``cam_from_enu`` rotation."""
        centre = self.scale * self.rotation @ image.projection_center() + self.translation
        return centre, image.cam_from_world().rotation.matrix() @ self.rotation.T


def merge_parts(parts: Sequence[PlacedPart]) -> pycolmap.Reconstruction:
    """One model in ENU of every part (module docstring), each image once."""
    merged = pycolmap.Reconstruction()
    next_camera, next_image = 1, 1
    taken: set[str] = set()
    for part in parts:
        rec = part.rec
        camera_ids: dict[int, int] = {}
        image_ids: dict[int, int] = {}
        for image_id in sorted(rec.reg_image_ids()):
            image = rec.image(image_id)
            if image.name not in part.names or image.name in taken:
                continue
            taken.add(image.name)
            if image.camera_id not in camera_ids:
                camera = pycolmap.Camera(rec.cameras[image.camera_id].todict())
                camera.camera_id = next_camera
                merged.add_camera_with_trivial_rig(camera)
                camera_ids[image.camera_id] = next_camera
                next_camera += 1
            centre, rotation = part.place(image)
            keypoints = np.array([p.xy for p in image.points2D]).reshape(-1, 2)
            new = pycolmap.Image(name=image.name, keypoints=keypoints, camera_id=camera_ids[image.camera_id],
                                 image_id=next_image)  # fmt: skip
            merged.add_image_with_trivial_frame(
                new, pycolmap.Rigid3d(pycolmap.Rotation3d(rotation), -rotation @ centre)
            )
            image_ids[image_id] = next_image
            next_image += 1
        for point in rec.points3D.values():
            elements = point.track.elements
            if not elements or any(e.image_id not in image_ids for e in elements):
                continue
            track = pycolmap.Track()
            for e in elements:
                track.add_element(image_ids[e.image_id], e.point2D_idx)
            xyz = part.scale * part.rotation @ point.xyz + part.translation
            merged.add_point3D(xyz, track, point.color)
    merged.update_point_3d_errors()
    return merged
