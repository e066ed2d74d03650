"""Joining the mapper's models where they share images, so that each image ends in one submodel.

COLMAP's incremental mapper, asked for several models, starts a new one where the last stopped and may
register up to ``max_model_overlap`` of the earlier models' images in it. Two models that share at
least ``merge_min_common_images`` images are aligned by the reprojections of the common images' points
(``pycolmap.align_reconstructions_via_reprojections``); the smaller one's other images join the larger
with that similarity, all points are triangulated anew from the database's verified matches with the
poses fixed (``pycolmap.triangulate_points``), and the union is bundle-adjusted (intrinsics fixed).
A union is kept only if its mean reprojection error stays within ``merge_max_reprojection_error_px``.
An image still in two models afterwards stays in the one where it observes the most points.
"""

from __future__ import annotations

import itertools
import logging
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pycolmap

from satsfm.sfm.config import SfmConfig

log = logging.getLogger(__name__)


def _names(rec: pycolmap.Reconstruction) -> dict[str, int]:
    return {rec.image(i).name: i for i in rec.reg_image_ids()}


Triangulate = Callable[[pycolmap.Reconstruction], pycolmap.Reconstruction]


def _union(base: pycolmap.Reconstruction, other: pycolmap.Reconstruction, base_from_other: pycolmap.Sim3d,
           triangulate: Triangulate) -> pycolmap.Reconstruction:  # fmt: skip
    """``other``'s images not in ``base`` added to a copy of it (ids as in the database), points anew."""
    union = pycolmap.Reconstruction(base)
    in_base = _names(base)
    for image_id in sorted(other.reg_image_ids()):
        image = other.image(image_id)
        if image.name in in_base:
            continue
        if not union.exists_camera(image.camera_id):
            union.add_camera_with_trivial_rig(other.cameras[image.camera_id])
        keypoints = np.array([p.xy for p in image.points2D]).reshape(-1, 2)
        new = pycolmap.Image(name=image.name, keypoints=keypoints, camera_id=image.camera_id, image_id=image_id)
        union.add_image_with_trivial_frame(new, base_from_other.transform_camera_world(image.cam_from_world()))
    union = triangulate(union)
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = options.refine_extra_params = options.refine_principal_point = False
    pycolmap.bundle_adjustment(union, options)
    union.update_point_3d_errors()
    return union


def _drop_shared(recs: list[pycolmap.Reconstruction]) -> None:
    """Each image only in the model where it observes the most points (the larger one on a tie; ``recs``
    largest first): the mapper's last registrations in a model are its weakest."""
    holders: dict[str, list[tuple[int, int]]] = {}  # name -> (points observed, model index)
    for k, rec in enumerate(recs):
        for name, image_id in _names(rec).items():
            holders.setdefault(name, []).append((rec.image(image_id).num_points3D, -k))
    for name, held in holders.items():
        keep = -max(held)[1]
        for _, minus_k in held:
            if -minus_k != keep:
                rec = recs[-minus_k]
                rec.deregister_frame(rec.find_image_with_name(name).frame_id)


def merge_overlapping(
    recs: list[pycolmap.Reconstruction], database: Path, image_dir: Path, work_dir: Path, conf: SfmConfig,
    options: pycolmap.IncrementalPipelineOptions,
) -> tuple[list[pycolmap.Reconstruction], list[dict]]:  # fmt: skip
    """The models after merging (see the module docstring), largest first, none sharing an image and none
    below ``conf.min_model_size``; and a record of every merge tried."""

    def triangulate(rec: pycolmap.Reconstruction) -> pycolmap.Reconstruction:
        shutil.rmtree(work_dir, ignore_errors=True)
        work_dir.mkdir(parents=True)
        return pycolmap.triangulate_points(rec, database, image_dir, work_dir, clear_points=True, options=options)

    recs = sorted(recs, key=lambda r: -r.num_reg_images())
    tried: list[dict] = []
    rejected: set[frozenset[frozenset[str]]] = set()  # pairs of models, by their images, not to try again
    merged = True
    while merged:
        merged = False
        for i, j in itertools.combinations(range(len(recs)), 2):
            names_i, names_j = set(_names(recs[i])), set(_names(recs[j]))
            common = names_i & names_j
            key = frozenset((frozenset(names_i), frozenset(names_j)))
            if len(common) < conf.merge_min_common_images or key in rejected:
                continue
            rejected.add(key)
            record = {"num_images": [recs[i].num_reg_images(), recs[j].num_reg_images()], "common": len(common)}
            tried.append(record)
            sim = pycolmap.align_reconstructions_via_reprojections(recs[j], recs[i])
            if sim is None:
                record["result"] = "no alignment"
                log.info("sfm merge: models of %d and %d images share %d: no alignment", *record["num_images"],
                         len(common))  # fmt: skip
                continue
            union = _union(recs[i], recs[j], sim, triangulate)
            error_px = union.compute_mean_reprojection_error()
            accepted = error_px <= conf.merge_max_reprojection_error_px
            record.update(union=union.num_reg_images(), reprojection_error_px=round(error_px, 3),
                          result="merged" if accepted else "reprojection error too large")  # fmt: skip
            log.info("sfm merge: models of %d and %d images share %d: union of %d, reprojection %.2f px, %s",
                     *record["num_images"], len(common), record["union"], error_px, record["result"])  # fmt: skip
            if accepted:
                recs = sorted([union] + [r for k, r in enumerate(recs) if k not in (i, j)],
                              key=lambda r: -r.num_reg_images())  # fmt: skip
                merged = True
                break
    shutil.rmtree(work_dir, ignore_errors=True)
    _drop_shared(recs)
    kept = sorted((r for r in recs if r.num_reg_images() >= conf.min_model_size), key=lambda r: -r.num_reg_images())
    return kept, tried
