"""Settings of the SfM stage (why each default: docs/experiments.md)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from satsfm.errors import SatsfmError

DOPPELGANGER_METHODS = ("none", "geo")


@dataclass(frozen=True)
class SfmConfig:
    """What the SfM stage does. Counts are per image unless said otherwise."""

    num_neighbors: int = 40
    """Retrieval pairs: each image is paired with its N most similar images (the paper's N = 40)."""
    vlad_clusters: int = 1024
    """Visual words of the VLAD global descriptor, learned on the collection's own SIFT."""
    query_expansion: int = 5
    """Average query expansion over this many neighbours before the top-N (0: off)."""
    prior_neighbors: int = 10
    """With position priors: each image is also paired with its nearest cameras ..."""
    prior_max_distance_m: float = 40.0
    """... no farther than this ..."""
    prior_max_heading_diff_deg: float = 90.0
    """... whose heading differs by at most this."""
    retrieval_with_priors: int = 5
    """With position priors, retrieval still adds this many pairs per image (catches wrong priors)."""
    geo_prune_distance_m: float = 80.0
    """With position priors (as their neighbours vote them), pairs farther apart than this cannot see the
    same thing."""
    geo_prune_duplicate_distance_m: float = 30.0
    """... and pairs verified as WATERMARK (near-duplicate views; no relative pose to check the heading by)
    farther apart than this."""
    geo_prune_max_yaw_diff_deg: float = 90.0
    """With heading priors, a verified relative yaw this far from the voted priors' is a doppelganger
    (look-alikes facing opposite ways are off by about 180 deg; the yaw of a pair verified by a homography,
    planar facades on a short baseline, can be tens of degrees off)."""
    geo_vote_max_yaw_diff_deg: float = 45.0
    """A prior and what a neighbour implies of it agree within this heading difference ..."""
    geo_vote_radius_m: float = 30.0
    """... and this distance."""
    max_image_size: int = 1600
    """Images are downsized to this longest side for SIFT, px."""
    max_num_features: int = 8192
    """SIFT features kept per image."""
    num_threads: int = 2
    """Feature extraction and matching, each image or pair on one thread. The verification's RANSAC draws
    from one random stream per thread, so with more than one a pair's inliers can differ from run to run
    (one pair of a 14-view walk's 34 in one CI run); one thread repeats them exactly."""
    mapping_num_threads: int = 1
    """Mapping and bundle adjustment. With two threads Ceres sums in a scheduling-dependent order, which an
    incremental mapper can grow into different models; one thread gives the same models run to run."""
    min_num_inliers: int = 30
    """Verification: a pair needs this many inliers (COLMAP's default 15 lets random pairs through) ..."""
    min_inlier_ratio: float = 0.6
    """... and at least this fraction of the raw matches as inliers."""
    ransac_max_trials: int = 1000
    """Verification dominates matching; 1000 trials gives the same inliers 3x faster."""
    doppelganger: str = "geo"
    """Doppelganger pruning: geo (cut edges between images that priors, checked by their neighbours, put far
    apart or turned; a no-op without priors) | none. See ``satsfm.sfm.doppelganger``."""
    min_model_size: int = 3
    """Models of fewer registered images are dropped."""
    init_min_num_inliers: int = 50
    """Initial pair: at least this many inliers ..."""
    init_min_tri_angle_deg: float = 8.0
    """... this triangulation angle ..."""
    init_max_forward_motion: float = 0.99
    """... and at most this forward motion (COLMAP's defaults, 100 inliers, 16 deg and 0.95, fail to start
    forward-walking sequences)."""
    abs_pose_min_num_inliers: int = 12
    """Registration of a new image: at least this many 2D-3D inliers ..."""
    abs_pose_min_inlier_ratio: float = 0.15
    """... at this ratio (COLMAP: 30 at 0.25; verified pairs already have >= 30 inliers at ratio 0.6, and
    where a walk turns a corner the next image sees few triangulated points)."""
    unknown_focal_35mm: float = 26.0
    """Cameras that neither a calibration nor EXIF describes are self-calibrated twice, from COLMAP's guess
    (1.2 x the longest side) and from the median 35 mm-equivalent focal length of the collection's cameras
    with a prior, or this (a phone's main camera) where none has one; the better mapping is kept."""
    self_calibrate: bool = True
    """Cameras not calibrated by the user: map once with their EXIF prior (or guess) fixed, refine their
    focal length and distortion, then the principal point of each seen by 3 or more views, on the largest
    model by bundle adjustment (``sfm.colmap.self_calibrate``), then map again with them; the second
    mapping is kept only when it registers at least as many images as the first. A run from another's
    matches (``matches_from``) maps once with the cameras as the other's models hold them."""
    self_calibrate_min_images: int = 1
    """A camera is refined only where the model holds this many of its images or more (one can do: the
    others' points pin its focal length down, and a diverged refinement is refused)."""
    self_calibrate_max_abs_k1: float = 0.5
    """A refinement ending at a larger radial distortion ``|k1|`` (or at a horizontal field of view outside
    ``camera.exif``'s plausible 8-140 deg) has diverged: that camera keeps its prior."""
    seed: int = 0
    """Seed of VLAD's clustering, verification's RANSAC and the mapper."""

    def validated(self) -> SfmConfig:
        if self.doppelganger not in DOPPELGANGER_METHODS:
            raise SatsfmError(
                f"sfm doppelganger method must be one of {', '.join(DOPPELGANGER_METHODS)}, not {self.doppelganger!r}"
            )
        for name in ("num_neighbors", "vlad_clusters", "max_image_size", "max_num_features", "num_threads",
                     "mapping_num_threads", "min_num_inliers", "ransac_max_trials", "min_model_size"):  # fmt: skip
            if getattr(self, name) < 1:
                raise SatsfmError(f"sfm {name} must be >= 1, got {getattr(self, name)}")
        if not 5.0 <= self.unknown_focal_35mm <= 1000.0:
            raise SatsfmError(f"sfm unknown_focal_35mm must be in 5..1000 mm, got {self.unknown_focal_35mm}")
        for name in ("min_inlier_ratio", "abs_pose_min_inlier_ratio"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise SatsfmError(f"sfm {name} must be in [0, 1], got {getattr(self, name)}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> SfmConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise SatsfmError(f"unknown sfm settings: {', '.join(unknown)}")
        return cls(**data)
