"""The merged ENU model's final bundle adjustment, the consensus positions as absolute priors.

Every image placed as an inlier of its part's consensus (status ``aligned``) has a hypothesis that
agrees with where the part puts it (within the consensus's reach, heading within three rotation
bandwidths): its position is a prior on the camera's centre, 1-sigma ``sigma_m`` when the hypothesis
states one (a phone's GPS fix) and ``crossview_sigma_m`` when it does not (a cross-view hypothesis),
under a Cauchy loss so that a hypothesis far off pulls little. The height, which the satellite does not
fix, is held where the alignment put it (``height_sigma_m``): the model stays levelled. COLMAP's pose-prior
bundle adjuster (pycolmap) first aligns the model to the priors by a robust Sim3, then refines camera
centres and points with the reprojection errors and the priors together. Rotations stay as aligned (the
consensus fixed each part's yaw with its hypotheses' headings too, which positions alone fix worse on a
short part), and the intrinsics as SfM calibrated them.
As OpenSfM does with GPS: the model is pulled onto the satellite's evidence as one, not part by part.

The model comes aligned already, so the adjustment should turn it little. Priors along a line (a walk
down one street) do not fix its roll about that line, and that Sim3 can flip it over: when the cameras'
median rotation change exceeds ``max_turn_deg`` the model is left as it was aligned, and the record says
so.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pycolmap

from satsfm.alignment.poses import ImagePose, hypothesis_arrays
from satsfm.consensus.kde import ConsensusConfig, nearest_within, residuals_at_m
from satsfm.crossview.hypotheses import HypothesisSet
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu


@dataclass(frozen=True)
class RefineConfig:
    """The prior bundle adjustment of the merged model (module docstring)."""

    enabled: bool = False
    """Off (the default: it did not do better than the consensus's similarities, docs/experiments.md): the
    merged model and the submission keep the parts' similarities as they are."""
    crossview_sigma_m: float = 1.0
    """1-sigma horizontal uncertainty of a hypothesis that states none (a cross-view one), m."""
    height_sigma_m: float = 1.0
    """1-sigma of each camera's height about where the alignment put it, m."""
    loss_scale: float = 1.0
    """Scale of the Cauchy loss on a prior's residual, in its sigmas."""
    min_priors: int = 3
    """With fewer priors the model is left as aligned (the Sim3 to the priors needs three)."""
    max_turn_deg: float = 3.0
    """A bundle adjustment that turns the cameras by more than this in the median is undone (module
    docstring), deg."""
    max_iterations: int = 100
    seed: int = 0
    """Seed of the Sim3's RANSAC."""


@dataclass(frozen=True)
class PositionPrior:
    """Where an image's camera centre should be in ENU, m, with a 1-sigma horizontal uncertainty."""

    east_m: float
    north_m: float
    up_m: float
    sigma_m: float


def consensus_priors(poses: Mapping[str, ImagePose], hyps: HypothesisSet, consensus: ConsensusConfig,
                     conf: RefineConfig) -> dict[str, PositionPrior]:  # fmt: skip
    """Per ``aligned`` image, the position of its hypothesis nearest where it is placed (relative to its
    reach) among those that agree as in the consensus (within reach, heading within three rotation
    bandwidths), at the placed height; images without one get none."""
    stems = sorted(stem for stem, pose in poses.items() if pose.status == "aligned" and stem in hyps.images)
    if not stems:
        return {}
    arrays = hypothesis_arrays(hyps, stems)
    placed = [poses[stem] for stem in stems]
    east_north_m = np.array([(pose.east_m, pose.north_m) for pose in placed])
    heading_deg = np.array([heading_pitch_roll_from_cam_from_enu(pose.cam_from_enu)[0] for pose in placed])
    residual_m = residuals_at_m(east_north_m, heading_deg, arrays, 3 * consensus.rotation_bandwidth_deg)
    chosen = nearest_within(residual_m, arrays.reach_m(consensus.inlier_delta_m, consensus))
    priors: dict[str, PositionPrior] = {}
    for i in np.nonzero(chosen >= 0)[0]:
        east, north = arrays.east_north_m[i, chosen[i]]
        stated_m = float(arrays.sigma[i, chosen[i]])
        priors[stems[i]] = PositionPrior(float(east), float(north), placed[i].up_m,
                                         stated_m if stated_m > 0 else conf.crossview_sigma_m)  # fmt: skip
    return priors


def refine_with_priors(rec: pycolmap.Reconstruction, priors: Mapping[str, PositionPrior],
                       conf: RefineConfig) -> tuple[pycolmap.Reconstruction, dict]:  # fmt: skip
    """``rec`` (ENU metres) bundle-adjusted with ``priors`` (by image stem), a copy (``rec`` itself when it
    is not), and a record: ``refined`` (False with ``reason`` when switched off, with too few priors or
    undone), the number of priors, how the solver ended, how far the cameras moved (median and largest,
    m) and turned (median, deg)."""
    by_stem = {Path(rec.image(i).name).stem: i for i in rec.reg_image_ids()}
    used = {stem: prior for stem, prior in priors.items() if stem in by_stem}
    record: dict = {"refined": False, "num_priors": len(used)}
    if not conf.enabled:
        return rec, {**record, "reason": "switched off"}
    if len(used) < conf.min_priors:
        return rec, {**record, "reason": f"{len(used)} prior(s) < {conf.min_priors}"}
    refined = pycolmap.Reconstruction(rec)
    pose_priors = []
    for stem, prior in sorted(used.items()):
        pose_prior = pycolmap.PosePrior(
            position=np.array([prior.east_m, prior.north_m, prior.up_m]),
            position_covariance=np.diag([prior.sigma_m**2, prior.sigma_m**2, conf.height_sigma_m**2]),
            coordinate_system=pycolmap.PosePriorCoordinateSystem.CARTESIAN,
        )
        pose_prior.corr_data_id = rec.image(by_stem[stem]).data_id
        pose_priors.append(pose_prior)
    options = pycolmap.BundleAdjustmentOptions(print_summary=False, constant_rig_from_world_rotation=True,
                                               refine_focal_length=False, refine_extra_params=False,
                                               refine_principal_point=False)  # fmt: skip
    options.ceres.solver_options.max_num_iterations = conf.max_iterations
    prior_options = pycolmap.PosePriorBundleAdjustmentOptions()
    prior_options.ceres.prior_position_loss_function_type = pycolmap.LossFunctionType.CAUCHY
    prior_options.ceres.prior_position_loss_scale = conf.loss_scale
    prior_options.alignment_ransac.random_seed = conf.seed
    ba_config = pycolmap.BundleAdjustmentConfig()
    for image_id in refined.reg_image_ids():
        ba_config.add_image(image_id)
    for point_id in refined.point3D_ids():
        ba_config.add_variable_point(point_id)
    adjuster = pycolmap.create_pose_prior_bundle_adjuster(options, prior_options, ba_config, pose_priors, refined)
    summary = adjuster.solve()
    moved_m, turned_deg = _change(rec, refined)
    record |= {"termination": summary.termination_type.name, "moved_median_m": float(np.median(moved_m)),
               "moved_max_m": float(moved_m.max()), "turned_median_deg": float(np.median(turned_deg))}  # fmt: skip
    if record["turned_median_deg"] > conf.max_turn_deg:
        return rec, {**record, "reason": f"undone: it turned the cameras by {record['turned_median_deg']:.1f} deg "
                                         f"in the median > {conf.max_turn_deg} (priors along a line do not fix "
                                         "the roll)"}  # fmt: skip
    refined.update_point_3d_errors()
    return refined, {**record, "refined": True}


def _change(before: pycolmap.Reconstruction, after: pycolmap.Reconstruction) -> tuple[np.ndarray, np.ndarray]:
    """Per registered image, how far its camera centre moved (m) and its rotation turned (deg)."""
    pairs = [(before.image(i), after.image(i)) for i in before.reg_image_ids()]
    moved_m = [np.linalg.norm(b.projection_center() - a.projection_center()) for a, b in pairs]
    turned_rad = [b.cam_from_world().rotation.angle_to(a.cam_from_world().rotation) for a, b in pairs]
    return np.array(moved_m), np.degrees(turned_rad)


def poses_in_model(poses: Mapping[str, ImagePose], rec: pycolmap.Reconstruction) -> dict[str, ImagePose]:
    """``poses`` with each image ``rec`` holds moved to its centre and rotation there (ENU)."""
    moved = dict(poses)
    for image_id in rec.reg_image_ids():
        image = rec.image(image_id)
        stem = Path(image.name).stem
        east, north, up = (float(v) for v in image.projection_center())
        moved[stem] = replace(poses[stem], east_m=east, north_m=north, up_m=up,
                              cam_from_enu=image.cam_from_world().rotation.matrix())  # fmt: skip
    return moved
