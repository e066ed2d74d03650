"""The COLMAP steps through pycolmap: cameras, SIFT extraction, matching a pair list, verified pairs,
incremental mapping. COLMAP's own log goes to a file; the caller shows progress."""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from satsfm.camera.exif import FULL_FRAME_DIAGONAL_MM, MAX_HFOV_DEG, MIN_HFOV_DEG, hfov_deg
from satsfm.errors import SatsfmError
from satsfm.io.wriva import WrivaIntrinsics
from satsfm.sfm.config import SfmConfig
from satsfm.sfm.pairs import Pair, ordered

log = logging.getLogger(__name__)


@contextlib.contextmanager
def colmap_log_to(log_dir: Path) -> Iterator[None]:
    """Send COLMAP's log to ``log_dir`` instead of the terminal while the block runs.

    glog writes ``log_dir/colmap.log.<time>.<pid>``; pycolmap's bindings switch glog's
    ``alsologtostderr`` back on, so the process's stderr file descriptor also goes to
    ``log_dir/colmap-stderr.log`` meanwhile, and ``sys.stderr`` (progress bars, Python warnings) and the
    root logger's handlers that write to it (satsfm's own log lines) are pointed at the terminal's stderr
    for the block.
    """
    log_dir.mkdir(parents=True, exist_ok=True)
    glog = pycolmap.logging
    before = glog.logtostderr, glog.alsologtostderr, glog.stderrthreshold, glog.log_dir
    glog.logtostderr, glog.alsologtostderr, glog.stderrthreshold = False, False, 3  # FATAL only on the terminal
    glog.log_dir = str(log_dir)
    glog.set_log_destination(glog.INFO, str(log_dir / "colmap.log."))
    sys.stderr.flush()
    terminal_fd = os.dup(2)
    python_stderr = sys.stderr
    handlers = [h for h in logging.getLogger().handlers
                if isinstance(h, logging.StreamHandler) and h.stream is python_stderr]  # fmt: skip
    with open(log_dir / "colmap-stderr.log", "ab") as capture:
        os.dup2(capture.fileno(), 2)
        sys.stderr = io.TextIOWrapper(os.fdopen(os.dup(terminal_fd), "wb"), write_through=True)
        for handler in handlers:
            handler.setStream(sys.stderr)
        try:
            yield
        finally:
            for handler in handlers:
                handler.setStream(python_stderr)
            sys.stderr.close()
            sys.stderr = python_stderr
            os.dup2(terminal_fd, 2)
            os.close(terminal_fd)
            glog.logtostderr, glog.alsologtostderr, glog.stderrthreshold, glog.log_dir = before


@dataclass(frozen=True)
class CameraSpec:
    """A COLMAP camera model and its parameters (COLMAP pixel convention: centres at +0.5); ``fixed``: a
    calibration, never refined; ``prior_focal``: whether the focal length is known well enough for COLMAP
    to trust it (an EXIF value, or a calibration) or only a starting guess."""

    model: str
    params: tuple[float, ...]
    fixed: bool = False
    prior_focal: bool = True

    @classmethod
    def from_wriva(cls, k: WrivaIntrinsics, *, fixed: bool = False, prior_focal: bool = True) -> CameraSpec:
        cx, cy = k.cx + 0.5, k.cy + 0.5  # OpenCV -> COLMAP pixel centres (docs/conventions.md)
        params: tuple[float, ...]
        if k.k1 == k.k2 == k.k3 == k.p1 == k.p2 == 0.0:
            model, params = "PINHOLE", (k.fx, k.fy, cx, cy)
        elif k.k3 == 0.0:
            model, params = "OPENCV", (k.fx, k.fy, cx, cy, k.k1, k.k2, k.p1, k.p2)
        else:
            model, params = "FULL_OPENCV", (k.fx, k.fy, cx, cy, k.k1, k.k2, k.p1, k.p2, k.k3, 0.0, 0.0, 0.0)
        return cls(model, params, fixed, prior_focal)

    @classmethod
    def self_calibrating(cls, focal_px: float, width: int, height: int, *, prior_focal: bool) -> CameraSpec:
        """A SIMPLE_RADIAL camera (focal, centred principal point, no distortion yet) for SfM to refine."""
        return cls("SIMPLE_RADIAL", (focal_px, width / 2.0, height / 2.0, 0.0), False, prior_focal)


def intrinsics_from_camera(model: str, width: int, height: int, params: Sequence[float]) -> WrivaIntrinsics:
    """A COLMAP camera as OpenCV intrinsics (pixel centres at integers; radial and tangential terms in
    OpenCV's form); the models ``satsfm`` writes and COLMAP's other perspective ones up to FULL_OPENCV's
    first five distortion terms. A :class:`SatsfmError` for a fisheye or unknown model."""
    p = [float(v) for v in params]
    if model == "SIMPLE_PINHOLE":
        fx = fy = p[0]
        rest: list[float] = []
    elif model in ("SIMPLE_RADIAL", "RADIAL"):
        fx = fy = p[0]
        rest = p[3:]
    else:
        if model not in ("PINHOLE", "OPENCV", "FULL_OPENCV"):
            raise SatsfmError(f"COLMAP camera model {model} is not supported here (a perspective model is needed)")
        fx, fy = p[0], p[1]
        p = [fx, p[2], p[3], *p[4:]]
        rest = p[3:]
    cx, cy = p[1] - 0.5, p[2] - 0.5
    k1, k2, p1, p2, k3 = 0.0, 0.0, 0.0, 0.0, 0.0
    if model in ("SIMPLE_RADIAL", "RADIAL"):
        k1, k2 = (rest + [0.0, 0.0])[:2]
    elif model in ("OPENCV", "FULL_OPENCV"):
        k1, k2, p1, p2 = rest[:4]
        k3 = rest[4] if model == "FULL_OPENCV" else 0.0
    return WrivaIntrinsics(fx, fy, cx, cy, width, height, k1, k2, k3, p1, p2)


def _extraction_options(conf: SfmConfig) -> pycolmap.FeatureExtractionOptions:
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = conf.num_threads
    ext.max_image_size = conf.max_image_size
    ext.sift.max_num_features = conf.max_num_features
    return ext


def extract_features(
    database: Path,
    image_dir: Path,
    groups: Sequence[tuple[CameraSpec, list[str]]],
    conf: SfmConfig,
    progress: Callable[[int], None] = lambda n: None,
) -> None:
    """SIFT for each group of image names, one COLMAP camera per group with the spec's parameters (and,
    for a spec without ``prior_focal``, COLMAP told that its focal length is a guess).

    The images are imported first, in the order given: the extractor's threads would otherwise number
    them in the order they finish, and the mapper's choices follow image ids (two runs of the demo, one
    under load, gave models 3e-5 apart from the same features)."""
    pycolmap.Database.open(database).close()  # creates it
    for spec, names in groups:
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = spec.model
        reader.camera_params = ",".join(f"{p:.10g}" for p in spec.params)
        pycolmap.import_images(database, image_dir, pycolmap.CameraMode.SINGLE, names, reader)
        if not spec.prior_focal:
            with pycolmap.Database.open(database) as db:
                camera_id = next(im.camera_id for im in db.read_all_images() if im.name == names[0])
                camera = db.read_camera(camera_id)
                camera.has_prior_focal_length = False
                db.update_camera(camera)
        pycolmap.extract_features(database, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=_extraction_options(conf),
                                  device=pycolmap.Device.cpu)  # fmt: skip
        progress(len(names))


def match_pairs(database: Path, pairs_path: Path, conf: SfmConfig) -> None:
    """Match and verify the listed pairs (strict verification, capped RANSAC)."""
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = conf.num_threads
    verification = pycolmap.TwoViewGeometryOptions()
    verification.min_num_inliers = conf.min_num_inliers
    verification.min_inlier_ratio = conf.min_inlier_ratio
    verification.ransac.max_num_trials = conf.ransac_max_trials
    verification.ransac.random_seed = conf.seed
    verification.compute_relative_pose = True  # the relative yaw, checked against heading priors
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = str(pairs_path)
    pycolmap.match_image_pairs(database, matching_options=matching, pairing_options=pairing,
                               verification_options=verification, device=pycolmap.Device.cpu)  # fmt: skip


@dataclass(frozen=True)
class VerifiedPair:
    """A verified image pair: its inlier matches (keypoint indices) and two-view geometry."""

    names: Pair
    inlier_matches: np.ndarray  # (M, 2) keypoint indices into names[0], names[1]
    config: str
    relative_yaw_deg: float | None
    """Heading of names[1] minus heading of names[0] from the relative rotation, for upright cameras
    (camera y down): ``atan2(-R[0, 2], R[2, 2])`` of ``cam1_from_cam0``; None when not estimated."""


def relative_yaw_deg(cam1_from_cam0: np.ndarray) -> float:
    """Heading change from camera 0 to camera 1 (clockwise positive) of two roughly upright cameras."""
    return float(np.degrees(np.arctan2(-cam1_from_cam0[0, 2], cam1_from_cam0[2, 2])))


def image_names_by_id(db: pycolmap.Database) -> dict[int, str]:
    return {im.image_id: im.name for im in db.read_all_images()}


def read_verified_pairs(database: Path, min_num_inliers: int) -> list[VerifiedPair]:
    """Pairs whose verified geometry has at least ``min_num_inliers`` inliers, names ordered."""
    with pycolmap.Database.open(database) as db:
        names = image_names_by_id(db)
        pair_ids, geometries = db.read_two_view_geometries()
        out = []
        for pair_id, tvg in zip(pair_ids, geometries, strict=True):
            matches = np.asarray(tvg.inlier_matches, dtype=np.int64).reshape(-1, 2)
            if len(matches) < min_num_inliers:
                continue
            id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
            a, b = names[id1], names[id2]
            pose = tvg.cam2_from_cam1
            yaw = relative_yaw_deg(pose.rotation.matrix()) if pose is not None else None
            if ordered(a, b) != (a, b):
                a, b, matches = b, a, matches[:, ::-1]
                yaw = -yaw if yaw is not None else None
            config = pycolmap.TwoViewGeometryConfiguration(tvg.config).name
            out.append(VerifiedPair((a, b), matches, config, yaw))
        return sorted(out, key=lambda p: p.names)


def remove_pairs(database: Path, pairs: Sequence[Pair]) -> None:
    """Delete the verified geometry (and so the mapper's edge) of ``pairs``; raw matches stay."""
    if not pairs:
        return
    with pycolmap.Database.open(database) as db:
        ids = {name: i for i, name in image_names_by_id(db).items()}
        for a, b in pairs:
            db.delete_two_view_geometry(ids[a], ids[b])


def read_descriptors(database: Path) -> dict[str, np.ndarray]:
    """SIFT descriptors ``(N, 128)`` float32 per image name."""
    with pycolmap.Database.open(database) as db:
        return {im.name: np.asarray(db.read_descriptors(im.image_id).to_float().data, dtype=np.float32)
                for im in db.read_all_images()}  # fmt: skip


def incremental_mapping(
    database: Path, image_dir: Path, out_dir: Path, conf: SfmConfig, next_image: Callable[[], None] = lambda: None
) -> dict[int, pycolmap.Reconstruction]:
    """All disjoint models (incremental mapper), with initialisation relaxed for forward-walking sequences."""
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = options.mapper.num_threads = conf.mapping_num_threads
    options.random_seed = options.mapper.random_seed = options.triangulation.random_seed = conf.seed
    options.multiple_models = True
    options.min_model_size = conf.min_model_size
    # nearly disjoint submodels (COLMAP requires > 0; joining more overlap: docs/experiments.md)
    options.max_model_overlap = 1
    options.mapper.init_min_num_inliers = conf.init_min_num_inliers
    options.mapper.init_min_tri_angle = conf.init_min_tri_angle_deg
    options.mapper.init_max_forward_motion = conf.init_max_forward_motion
    options.mapper.abs_pose_min_num_inliers = conf.abs_pose_min_num_inliers
    options.mapper.abs_pose_min_inlier_ratio = conf.abs_pose_min_inlier_ratio
    # Cameras stay as given: known intrinsics are right, and a focal refined on the first weak pairs of a
    # forward walk drifts (Lund: 1035 px -> 388..2071 px, 2 of 29 images registered); estimated
    # cameras are calibrated on a first model instead (``self_calibrate``).
    options.ba_refine_focal_length = False
    options.ba_refine_extra_params = False
    options.ba_refine_principal_point = False
    out_dir.mkdir(parents=True, exist_ok=True)
    return pycolmap.incremental_mapping(database, image_dir, out_dir, options=options, next_image_callback=next_image)


def self_calibrate(database: Path, rec: pycolmap.Reconstruction, num_threads: int,
                   fixed_camera_ids: Collection[int] = (), min_images: int = 1,
                   min_images_for_principal_point: int = 3,
                   max_abs_k1: float = 0.5,
                   max_principal_point_offset: float = 0.1) -> dict[int, list[float] | None]:  # fmt: skip
    """Refine the focal length and distortion of ``rec``'s cameras that ``min_images`` or more of its
    images see (but ``fixed_camera_ids``) by bundle adjustment, then also the principal point of those
    that ``min_images_for_principal_point`` or more see (fewer cannot pin it down), and write them to the
    database. A principal point that moves more than ``max_principal_point_offset`` of the image's size
    off its centre leaves that camera's focal-only refinement; a camera whose refined focal length implies
    a horizontal field of view outside ``MIN_HFOV_DEG`` .. ``MAX_HFOV_DEG`` or whose ``|k1|`` exceeds
    ``max_abs_k1`` (a diverged refinement) keeps its parameters. Returns per camera tried its new
    parameters, None where refused."""
    images_per_camera: dict[int, int] = {}
    for image_id in rec.reg_image_ids():
        camera_id = rec.image(image_id).camera_id
        images_per_camera[camera_id] = images_per_camera.get(camera_id, 0) + 1
    refined = [c for c, n in sorted(images_per_camera.items()) if n >= min_images and c not in fixed_camera_ids]
    well_seen = [c for c in refined if images_per_camera[c] >= min_images_for_principal_point]
    params: dict[int, np.ndarray] = {}
    for refine_principal_point, variable in ((False, refined), (True, well_seen)):
        if not variable:
            continue
        options = pycolmap.BundleAdjustmentOptions()
        options.refine_focal_length = options.refine_extra_params = True
        options.refine_principal_point = refine_principal_point
        options.ceres.solver_options.num_threads = num_threads
        config = pycolmap.BundleAdjustmentConfig()
        for image_id in rec.reg_image_ids():
            config.add_image(image_id)
        for camera_id in rec.cameras:
            if camera_id not in variable:
                config.set_constant_cam_intrinsics(camera_id)
        config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
        pycolmap.create_default_bundle_adjuster(options, config, rec).solve()
        for camera_id in variable:
            camera = rec.cameras[camera_id]
            centre = np.array([camera.width, camera.height]) / 2
            off = np.abs(np.array([camera.principal_point_x, camera.principal_point_y]) - centre)
            if np.all(off <= 2 * max_principal_point_offset * centre):
                params[camera_id] = np.array(camera.params)  # else the focal-only refinement stands
    with pycolmap.Database.open(database) as db:
        calibrated: dict[int, list[float] | None] = {}
        for camera in db.read_all_cameras():
            if camera.camera_id not in refined:
                continue
            new = params.get(camera.camera_id)
            if new is not None:
                trial = rec.cameras[camera.camera_id]
                fov = hfov_deg(float(np.mean(new[trial.focal_length_idxs()])), camera.width)
                k1 = float(new[trial.extra_params_idxs()[0]]) if len(trial.extra_params_idxs()) else 0.0
                if not (MIN_HFOV_DEG <= fov <= MAX_HFOV_DEG and abs(k1) <= max_abs_k1):
                    new = None
            if new is None:
                calibrated[camera.camera_id] = None
                continue
            camera.params = new  # type: ignore[assignment]
            db.update_camera(camera)
            calibrated[camera.camera_id] = [float(v) for v in camera.params]
        return calibrated


def adopt_cameras(database: Path, recs: Iterable[pycolmap.Reconstruction]) -> tuple[int, set[str]]:
    """Write into the database the cameras that ``recs`` register their images with (as another mapping
    calibrated them), matched by image name and told they have a prior focal length; how many cameras were
    written, and the names of the database's images that those cameras hold."""
    with pycolmap.Database.open(database) as db:
        camera_id_of = {im.name: im.camera_id for im in db.read_all_images()}
        cameras = {c.camera_id: c for c in db.read_all_cameras()}
        adopted: set[int] = set()
        for rec in recs:
            for image_id in rec.reg_image_ids():
                image = rec.image(image_id)
                camera_id = camera_id_of.get(image.name)
                if camera_id is None or camera_id in adopted:
                    continue
                camera, theirs = cameras[camera_id], rec.cameras[image.camera_id]
                if (camera.model, camera.width, camera.height) != (theirs.model, theirs.width, theirs.height):
                    continue
                camera.params = theirs.params  # type: ignore[assignment]
                camera.has_prior_focal_length = True
                db.update_camera(camera)
                adopted.add(camera_id)
        return len(adopted), {name for name, camera_id in camera_id_of.items() if camera_id in adopted}


def fixed_camera_ids(database: Path, fixed_names: Collection[str]) -> set[int]:
    """The database's camera ids of the images named (their calibrated cameras)."""
    with pycolmap.Database.open(database) as db:
        return {im.camera_id for im in db.read_all_images() if im.name in fixed_names}


def set_guessed_focals(database: Path, focal_35mm: float) -> None:
    """Start every camera whose focal length is a guess (no prior: neither a calibration nor EXIF) at a 35
    mm-equivalent ``focal_35mm`` (mm, over the image diagonal), principal point centred, no distortion."""
    with pycolmap.Database.open(database) as db:
        for camera in db.read_all_cameras():
            if camera.has_prior_focal_length:
                continue
            params = np.zeros(len(camera.params))
            diagonal_px = np.hypot(camera.width, camera.height)
            params[camera.focal_length_idxs()] = focal_35mm * diagonal_px / FULL_FRAME_DIAGONAL_MM
            params[camera.principal_point_idxs()] = camera.width / 2.0, camera.height / 2.0
            camera.params = params.tolist()
            db.update_camera(camera)


def focal_priors_35mm(database: Path) -> tuple[list[float], int]:
    """The 35 mm-equivalent focal lengths (mm) of the images whose camera has a prior focal length (one per
    image), and how many cameras have none."""
    with pycolmap.Database.open(database) as db:
        cameras = {c.camera_id: c for c in db.read_all_cameras()}
        priors = [
            FULL_FRAME_DIAGONAL_MM * c.mean_focal_length() / float(np.hypot(c.width, c.height))
            for c in (cameras[im.camera_id] for im in db.read_all_images())
            if c.has_prior_focal_length
        ]
        return priors, sum(not c.has_prior_focal_length for c in cameras.values())
