"""The merged model's bundle adjustment with position priors (COLMAP's pose-prior bundle adjuster)."""

import numpy as np
import pycolmap

from satsfm.alignment.refine import PositionPrior, RefineConfig, refine_with_priors
from satsfm.geo.similarity import Similarity
from satsfm.sfm.submodel import read_submodels

ON = RefineConfig(enabled=True)


def _enu_model(walk_run) -> pycolmap.Reconstruction:
    """The campus walk's largest submodel in a stand-in ENU frame: scaled by 2.5, turned by 30 deg."""
    _, out = walk_run
    rec = pycolmap.Reconstruction(read_submodels(out)[0].path)
    rotation = np.eye(3)
    rotation[:2, :2] = Similarity.from_yaw(1.0, 30.0, np.zeros(2)).rotation
    rec.transform(pycolmap.Sim3d(2.5, pycolmap.Rotation3d(rotation), np.array([10.0, -5.0, 1.6])))
    return rec


def _centres(rec: pycolmap.Reconstruction) -> dict[str, np.ndarray]:
    return {rec.image(i).name: rec.image(i).projection_center().copy() for i in rec.reg_image_ids()}


def test_the_prior_bundle_adjustment_moves_an_offset_model_back(walk_run):
    """Priors where the cameras were (1 m sigma); the model then moved 3 m east, 2 m south and turned by
    2 deg about up: the bundle adjustment puts every camera back within 0.2 m."""
    rec = _enu_model(walk_run)
    truth = _centres(rec)
    priors = {name.rsplit(".", 1)[0]: PositionPrior(*c, sigma_m=1.0) for name, c in truth.items()}
    turn = np.eye(3)
    turn[:2, :2] = Similarity.from_yaw(1.0, 2.0, np.zeros(2)).rotation
    rec.transform(pycolmap.Sim3d(1.0, pycolmap.Rotation3d(turn), np.array([3.0, -2.0, 0.0])))
    offset_m = [np.linalg.norm(c - truth[name]) for name, c in _centres(rec).items()]
    rec, record = refine_with_priors(rec, priors, ON)
    error_m = [np.linalg.norm(c - truth[name]) for name, c in _centres(rec).items()]
    print(f"\n{len(priors)} priors: offset {min(offset_m):.2f}-{max(offset_m):.2f} m, after the bundle adjustment "
          f"at most {max(error_m):.3f} m off; {record}")  # fmt: skip
    assert min(offset_m) > 3.0
    assert record["refined"] and record["num_priors"] == len(truth) >= 10
    assert max(error_m) <= 0.2
    assert rec.compute_mean_reprojection_error() < 1.0


def test_one_far_prior_pulls_little_and_too_few_leave_the_model_as_it_is(walk_run):
    """A prior 30 m off among priors where the cameras are moves its camera less than 0.5 m (the Cauchy
    loss); with two priors the model is not touched, and the record says why."""
    rec = _enu_model(walk_run)
    truth = _centres(rec)
    priors = {name.rsplit(".", 1)[0]: PositionPrior(*c, sigma_m=1.0) for name, c in truth.items()}
    far = sorted(priors)[len(priors) // 2]
    priors[far] = PositionPrior(priors[far].east_m + 30.0, priors[far].north_m, priors[far].up_m, sigma_m=1.0)
    refined, record = refine_with_priors(rec, priors, ON)
    assert record["refined"]
    error_m = {name.rsplit(".", 1)[0]: float(np.linalg.norm(c - truth[name])) for name, c in _centres(refined).items()}
    print(f"\nthe camera with the far prior moved {error_m[far]:.3f} m, the others at most "
          f"{max(v for k, v in error_m.items() if k != far):.3f} m")  # fmt: skip
    assert error_m[far] < 0.5 and max(error_m.values()) < 0.5
    two = dict(sorted(priors.items())[:2])
    same, record = refine_with_priors(rec, two, ON)
    assert same is rec and not record["refined"] and record["reason"] == "2 prior(s) < 3"
