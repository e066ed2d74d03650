"""Images no reliable part placed, registered into the merged ENU model by what they share with it.

An image SfM left out, or one of a submodel the consensus could not align, may still have verified
matches (``OUT/sfm/database.db``) with images the merged model holds. Each inlier match whose keypoint
in the placed image observes one of the model's 3D points is a 2D-3D correspondence; COLMAP's absolute
pose estimator (LO-RANSAC, then refinement; pycolmap) on those, with the image's camera as the database
holds it (EXIF or the default prior), gives its pose in ENU. Accepted with at least ``min_pose_inliers``
inliers making at least ``min_inlier_ratio`` of the correspondences, the image joins the merged model
(its inlier keypoints observe the points they matched). One round: an image registered here lends no
points to the next.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap


@dataclass(frozen=True)
class RegisterConfig:
    """Registration of the images no part placed (module docstring)."""

    enabled: bool = True
    min_pair_inliers: int = 15
    """A verified pair with fewer inlier matches lends no correspondences."""
    min_pose_inliers: int = 20
    """An absolute pose with fewer inliers is refused ..."""
    min_inlier_ratio: float = 0.25
    """... and one whose inliers are a smaller fraction of the correspondences."""
    max_error_px: float = 12.0
    """RANSAC's reprojection threshold, px (COLMAP's mapper's)."""
    seed: int = 0
    """Seed of the RANSAC."""


@dataclass(frozen=True)
class Registration:
    """One image registered into the merged model: its ENU pose and what it rests on."""

    name: str
    centre_enu_m: np.ndarray  # (3,)
    cam_from_enu: np.ndarray  # (3, 3)
    num_correspondences: int
    num_inliers: int
    matched: dict[str, int]
    """Per placed image name, the inlier correspondences through its points."""

    def record(self) -> dict:
        """What ``OUT/aligned/alignment.json`` keeps of it."""
        return {"num_correspondences": self.num_correspondences, "num_inliers": self.num_inliers,
                "matched": {name: n for name, n in sorted(self.matched.items()) if n > 0}}  # fmt: skip


def _correspondences(db: pycolmap.Database, image_id: int, model_ids: dict[int, pycolmap.Image],
                     conf: RegisterConfig) -> tuple[list[int], list[int], list[str]]:  # fmt: skip
    """Per keypoint of ``image_id`` matched to a model point (the first match found, placed images by
    database id): its keypoint index, the point's id and the placed image's name."""
    keypoints: list[int] = []
    points: list[int] = []
    via: list[str] = []
    seen: set[int] = set()
    for other_id in sorted(model_ids):
        if other_id == image_id or not db.exists_two_view_geometry(image_id, other_id):
            continue
        matches = np.asarray(db.read_two_view_geometry(image_id, other_id).inlier_matches).reshape(-1, 2)
        if len(matches) < conf.min_pair_inliers:
            continue
        placed = model_ids[other_id]
        for mine, theirs in matches:
            point2D = placed.points2D[int(theirs)]
            if int(mine) in seen or not point2D.has_point3D():
                continue
            seen.add(int(mine))
            keypoints.append(int(mine))
            points.append(int(point2D.point3D_id))
            via.append(placed.name)
    return keypoints, points, via


def register_images(merged: pycolmap.Reconstruction, database: Path, stems: Collection[str],
                    conf: RegisterConfig) -> dict[str, Registration]:  # fmt: skip
    """Register each image of ``stems`` not in ``merged`` into ``merged`` (ENU metres) by absolute pose
    where it can (module docstring); ``merged`` gains each registered image. Returns them by stem (none
    without a database: a run folder whose SfM stage kept none)."""
    if not conf.enabled or not stems or merged.num_reg_images() == 0 or not database.exists():
        return {}
    estimation = pycolmap.AbsolutePoseEstimationOptions()
    estimation.ransac.max_error = conf.max_error_px
    estimation.ransac.random_seed = conf.seed
    by_name = {merged.image(i).name: merged.image(i) for i in merged.reg_image_ids()}
    registered: dict[str, Registration] = {}
    with pycolmap.Database.open(database) as db:
        db_ids = {im.name: im.image_id for im in db.read_all_images()}
        model_ids = {db_ids[name]: image for name, image in by_name.items() if name in db_ids}
        wanted = set(stems)
        for name in sorted(n for n in db_ids if Path(n).stem in wanted and n not in by_name):
            image_id = db_ids[name]
            keypoint_idx, point_ids, via = _correspondences(db, image_id, model_ids, conf)
            if len(keypoint_idx) < conf.min_pose_inliers:
                continue
            keypoints = np.asarray(db.read_keypoints(image_id), float)[:, :2]
            camera = db.read_camera(db.read_image(image_id).camera_id)
            xyz = np.array([merged.point3D(p).xyz for p in point_ids])
            found = pycolmap.estimate_and_refine_absolute_pose(keypoints[keypoint_idx], xyz, camera, estimation)
            if found is None:
                continue
            inlier = np.asarray(found["inlier_mask"], bool)
            if inlier.sum() < conf.min_pose_inliers or inlier.mean() < conf.min_inlier_ratio:
                continue
            cam_from_enu = found["cam_from_world"]
            _add_image(merged, name, keypoints, camera, cam_from_enu,
                       [(k, p) for k, p, ok in zip(keypoint_idx, point_ids, inlier, strict=True) if ok])  # fmt: skip
            matched: dict[str, int] = {}
            for placed, ok in zip(via, inlier, strict=True):
                matched[placed] = matched.get(placed, 0) + int(ok)
            registered[Path(name).stem] = Registration(name, np.asarray(cam_from_enu.inverse().translation, float),
                                            cam_from_enu.rotation.matrix(), len(keypoint_idx), int(inlier.sum()),
                                            matched)  # fmt: skip
    return registered


def _add_image(merged: pycolmap.Reconstruction, name: str, keypoints: np.ndarray, camera: pycolmap.Camera,
               cam_from_enu: pycolmap.Rigid3d, observations: list[tuple[int, int]]) -> None:  # fmt: skip
    """``name`` into ``merged`` with a camera of its own at ``cam_from_enu``, its keypoints observing the
    points of ``observations`` (keypoint index, point id)."""
    camera = pycolmap.Camera(camera.todict())
    camera.camera_id = max(merged.cameras, default=0) + 1
    merged.add_camera_with_trivial_rig(camera)
    image = pycolmap.Image(name=name, keypoints=keypoints, camera_id=camera.camera_id,
                           image_id=max(merged.images, default=0) + 1)  # fmt: skip
    merged.add_image_with_trivial_frame(image, cam_from_enu)
    for keypoint, point_id in observations:
        merged.add_observation(point_id, pycolmap.TrackElement(image.image_id, keypoint))
