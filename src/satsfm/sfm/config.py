"""Settings of the SfM stage, with the measured reasons for their defaults."""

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
    """Average query expansion over this many neighbours before the top-N (0: off). Top-40 recall of the
    pairs of a 320-image synthetic site that share facades and verify with >= 50 inliers (2040 pairs):
    64 words 0.63, 256 words 0.74, 256 + QE 0.81, 512 + QE 0.87, 1024 + QE 0.91."""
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
    farther apart than this. Campus, 60 views: 2 of the 177 look-alike pairs are WATERMARK, 49 and 51 m
    apart, and these two alone glued the loop's halves after the other cuts."""
    geo_prune_max_yaw_diff_deg: float = 90.0
    """With heading priors, a verified relative yaw this far from the voted priors' is a doppelganger.
    Look-alikes facing opposite ways are off by about 180 deg. Wide, as the yaw of a pair COLMAP verified
    by a homography (planar facades, short baselines) is taken from its decomposition: campus, 60 views,
    true pairs (under 30 m apart) off by 3.2 deg in the median, 25 deg at the 90th percentile and up to
    64 deg for PLANAR ones (173), 0.1 / 1.0 deg for CALIBRATED ones (131); a 14-view walk had PLANAR pairs
    70 deg off. At 45 deg the campus lost 26 true pairs and 163 of its 177 look-alike pairs, at 90 deg 21
    and 162; the walk (30% simulated outliers) 5 of 36 against 1. From the essential matrix of the
    inliers instead: median 1.3, 90th percentile 31 deg, for 15 s more."""
    geo_vote_max_yaw_diff_deg: float = 45.0
    """A prior and what a neighbour implies of it agree within this heading difference ..."""
    geo_vote_radius_m: float = 30.0
    """... and this distance. Campus, 60 views: 20, 30 and 50 m vote alike (the implications cluster at
    the image and at its twin)."""
    max_image_size: int = 1600
    max_num_features: int = 8192
    num_threads: int = 2
    """Feature extraction and matching (each image or pair on one thread: results do not depend on it)."""
    mapping_num_threads: int = 1
    """Mapping and bundle adjustment. With two threads Ceres sums in a scheduling-dependent order: two
    mappings of one 40-image database put camera centres 5e-15 apart, and an incremental mapper can grow
    that. One thread: identical models in repeated runs here (one CI run of a 14-image walk still put a
    camera 7e-4 units off), in the same time at 40 and 120 images, 82 s against 78 s at 300 (Ceres
    threads only large problems)."""
    min_num_inliers: int = 30
    """Verification: COLMAP's default 15 lets random pairs through (sfm_notes.md)."""
    min_inlier_ratio: float = 0.6
    ransac_max_trials: int = 1000
    """Verification dominates matching; 1000 trials gives the same inliers 3x faster."""
    doppelganger: str = "geo"
    """Doppelganger pruning: geo (cut edges between images that priors, checked by their neighbours, put far
    apart or turned; a no-op without priors) | none. See ``satsfm.sfm.doppelganger``."""
    min_model_size: int = 3
    init_min_num_inliers: int = 50
    init_min_tri_angle_deg: float = 8.0
    init_max_forward_motion: float = 0.99
    """COLMAP's defaults (100 inliers, 16 deg, 0.95) fail to start forward-walking sequences. At 4 deg a
    two-zones submodel (120 images) started from a pair 2.6 m apart seeing mostly flat ground and one
    facade (a PLANAR two-view geometry): its relative rotation came out 12 deg wrong, every later image
    followed (centre errors 10.5 m median after a similarity fit, up 177 deg off, reprojection 0.69 px
    against 0.21-0.27 px for the other submodels); at 8 deg it starts elsewhere and is right (0.21 m).
    Lund (29 of 29), campus (80 images) and large are unchanged; the demo's P90 moved 5.72 -> 5.73 m."""
    abs_pose_min_num_inliers: int = 12
    abs_pose_min_inlier_ratio: float = 0.15
    """Registration of a new image (COLMAP: 30 inliers at ratio 0.25): verified pairs already have >= 30
    inliers at ratio 0.6, and where a walk turns a corner the next image sees few of the triangulated
    points (two-zones, 120 images: 20 / 0.25 leave 5 submodels, 12 / 0.15 leave 4, zone 0 in one). The cost:
    weak registrations get through (there, zone 0's 55 views 0.27 m off in the median after a similarity
    fit, one 7.9 m; at 30 / 0.25, 33 + 21 views, at most 0.13 m). End to end the relaxed ones win: the
    scenario suite (40 views) at 30 / 0.25 ends with fewer views within 5 m on two-zones (82.5% -> 70%),
    degraded 3 (92.5% -> 77.5%) and degraded 4 (82.5% -> 72.5%), the same on the other five."""
    self_calibrate: bool = True
    """Estimated cameras: map once with the focal prior fixed, refine the cameras on the largest model
    by bundle adjustment, then map again with them (Lund: 2 -> 29 of 29 images registered)."""
    seed: int = 0

    def validated(self) -> SfmConfig:
        if self.doppelganger not in DOPPELGANGER_METHODS:
            raise SatsfmError(
                f"sfm doppelganger method must be one of {', '.join(DOPPELGANGER_METHODS)}, not {self.doppelganger!r}"
            )
        for name in ("num_neighbors", "vlad_clusters", "max_image_size", "max_num_features", "num_threads",
                     "mapping_num_threads", "min_num_inliers", "ransac_max_trials", "min_model_size"):  # fmt: skip
            if getattr(self, name) < 1:
                raise SatsfmError(f"sfm {name} must be >= 1, got {getattr(self, name)}")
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
