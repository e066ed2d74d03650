"""The baseline: each submodel aligned to its images' top-1 hypotheses as COLMAP's model_aligner would
(pycolmap's robust Sim3 from the camera centres), no KDE, no splits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap

from satsfm.alignment.merge import PlacedPart
from satsfm.alignment.poses import CAMERA_HEIGHT_M, ImagePose
from satsfm.crossview.hypotheses import HypothesisSet
from satsfm.geo.similarity import Similarity, robust_sim3d
from satsfm.sfm.submodel import Submodel


def robust_sim3_to_xy(src_xyz: np.ndarray, dst_xy: np.ndarray, threshold_m: float, seed: int = 0) -> Similarity | None:
    """pycolmap's LO-RANSAC Sim3 (the estimator behind its alignment to locations) from 3-D points to
    horizontal targets put at the camera height, or None when it finds none.

    The targets get 1 cm of seeded height jitter: the estimator returns None for exactly coplanar ones."""
    rng = np.random.default_rng(seed)
    dst = np.column_stack([dst_xy, CAMERA_HEIGHT_M + rng.normal(0.0, 0.01, len(dst_xy))])
    return robust_sim3d(src_xyz, dst, threshold_m, seed)


def baseline_poses(submodels: list[Submodel], recs: dict[int, pycolmap.Reconstruction], hyps: HypothesisSet,
                    threshold_m: float) -> dict[str, ImagePose]:  # fmt: skip
    """Each submodel's camera centres aligned to the top-1 positions by ``robust_sim3_to_xy`` (COLMAP
    model_aligner style: no KDE, no splits)."""
    poses = {}
    for sub in submodels:
        rec = recs[sub.id]
        names = [n for n in sub.names if Path(n).stem in hyps.images]
        if len(names) < 3:
            continue
        images = [rec.find_image_with_name(n) for n in names]
        centres = np.array([im.projection_center() for im in images])
        tops = [hyps.images[Path(n).stem].hypotheses[0] for n in names]
        targets = np.array([[top.east_m, top.north_m] for top in tops])
        enu_from_model = robust_sim3_to_xy(centres, targets, threshold_m)
        if enu_from_model is None:
            continue
        part = PlacedPart(rec, frozenset(names), enu_from_model.scale, enu_from_model.rotation,
                          enu_from_model.translation)  # fmt: skip
        for name, image in zip(names, images, strict=True):
            centre, cam_from_enu = part.place(image)
            poses[Path(name).stem] = ImagePose(Path(name).stem, float(centre[0]), float(centre[1]), float(centre[2]),
                                               cam_from_enu, 0.5, "baseline-aligned", sub.id, None)  # fmt: skip
    return poses
