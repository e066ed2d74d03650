"""Is the synthetic world realistic enough for the real tools? Cross-view NCC, SIFT, COLMAP."""

import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest

from satsfm.crossview.bev import BevGrid, ground_to_bev, masked_ncc, overhead_to_bev
from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll
from satsfm.geo.raster import GeoRaster
from satsfm.io.wriva import read_metadata
from satsfm.sfm.colmap import CameraSpec
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.devices import camera_of_image
from satsfm.synthetic.generate import GROUND_SUN, load_site_record, make_scene, synthesize_site
from satsfm.synthetic.render import INSTANCE_GROUND, Camera, Renderer
from tests.conftest import undistorted

SIFT = cv2.SIFT_create()


def sift(image: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    keypoints, descriptors = SIFT.detectAndCompute(image, None)
    return np.float32([k.pt for k in keypoints]), descriptors


def verified_inliers(a: tuple, b: tuple) -> tuple[int, float]:
    """Ratio-test SIFT matches, fundamental matrix by RANSAC (1 px): (inliers, inliers / matches)."""
    (pa, da), (pb, db) = a, b
    if da is None or db is None or len(pa) < 8 or len(pb) < 8:
        return 0, 0.0
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [m for m, n in (p for p in pairs if len(p) == 2) if m.distance < 0.8 * n.distance]
    if len(good) < 8:
        return 0, 0.0
    _, mask = cv2.findFundamentalMat(pa[[m.queryIdx for m in good]], pb[[m.trainIdx for m in good]],
                                     cv2.FM_RANSAC, 1.0, 0.999)  # fmt: skip
    inliers = int(mask.sum()) if mask is not None else 0
    return inliers, inliers / len(good)


def _gray(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2GRAY)


def test_bev_of_ground_image_matches_ortho_at_the_true_pose(campus_site):
    """Masked NCC of a ground image's BEV against the ortho: true pose vs 5 m and 45 deg off."""
    record, conf = load_site_record(campus_site)
    renderer = Renderer(make_scene(conf), GROUND_SUN)
    ortho = cv2.cvtColor(GeoRaster(next((campus_site / "maxar").iterdir())).read_rgb(), cv2.COLOR_RGB2GRAY)
    he, gsd = conf.half_extent_m, conf.gsd_m
    px_from_xy = np.array([[1 / gsd, 0, he / gsd - 0.5], [0, -1 / gsd, he / gsd - 0.5]])
    grid = BevGrid(resolution_m=0.5)
    rng = np.random.default_rng(0)
    scores = []
    for stem, im in record["images"].items():
        c = np.array(im["center_grid_m"])
        R = cam_from_enu_from_heading_pitch_roll(im["heading_grid_deg"], im["pitch_deg"], im["roll_deg"])
        camera = camera_of_image(record, stem)
        ground_mask = undistorted(
            (renderer.render(camera, R, c).instance == INSTANCE_GROUND).astype(np.float32), camera
        )
        image = undistorted(_gray(campus_site / "ground" / f"{stem}.jpg").astype(np.float32), camera)
        args = (camera.camera_matrix, im["pitch_deg"], im["roll_deg"], c[2], grid)
        bev, valid = ground_to_bev(image, *args)
        mask = valid & (ground_to_bev(ground_mask, *args)[0] > 0.99)

        def ncc(dx=0.0, dy=0.0, dh=0.0, c=c, im=im, bev=bev, mask=mask):
            crop = overhead_to_bev(ortho, px_from_xy, (c[0] + dx, c[1] + dy), im["heading_grid_deg"] + dh, grid)
            return masked_ncc(bev, crop, mask)

        angles = rng.uniform(0, 2 * np.pi, 6)
        scores.append([ncc(), np.mean([ncc(5 * np.cos(a), 5 * np.sin(a)) for a in angles]), ncc(dh=45), ncc(dh=-45)])
    true, off_5m, plus_45, minus_45 = np.mean(scores, axis=0)
    print(f"BEV NCC: true {true:.3f}, 5 m off {off_5m:.3f}, +45 deg {plus_45:.3f}, -45 deg {minus_45:.3f}")
    assert true > 0.45
    assert true > off_5m + 0.25 and true > max(plus_45, minus_45) + 0.3


def test_doppelganger_facades_match_like_the_same_facade():
    """View A of a facade vs a view 2 m aside (same facade) and vs the same relative view of its copy."""
    conf = SynthConfig(scenario="campus", half_extent_m=60.0)
    scene = make_scene(conf)
    renderer = Renderer(scene, GROUND_SUN)
    camera = Camera.from_hfov(conf.width, conf.height, conf.hfov_deg)
    north, south = scene.layout.buildings[0], scene.layout.buildings[1]  # copies, turned by 180 deg
    assert (north.style, north.half_w, north.height) == (south.style, south.half_w, south.height)

    def view(building, offset_m: float, side_m: float = 0.0):
        # A camera 9 m in front of the building's +y' face, looking at it obliquely.
        yaw = np.radians(building.yaw_deg)
        fwd, right = np.array([-np.sin(yaw), np.cos(yaw)]), np.array([np.cos(yaw), np.sin(yaw)])
        pos = np.array([building.cx, building.cy]) + fwd * (building.half_d + 9.0) + right * (side_m + offset_m)
        heading = np.degrees(np.arctan2(-fwd[0], -fwd[1])) - 20.0  # facing the face, turned 20 deg
        R = cam_from_enu_from_heading_pitch_roll(heading, -3.0, 0.0)
        return cv2.cvtColor(renderer.render(camera, R, np.array([*pos, 1.6])).rgb, cv2.COLOR_RGB2GRAY)

    reference = sift(view(north, 0.0))
    same, _ = verified_inliers(reference, sift(view(north, 2.0)))
    copy, _ = verified_inliers(reference, sift(view(south, 2.0)))
    unrelated, _ = verified_inliers(reference, sift(view(scene.layout.buildings[2], 2.0)))
    print(f"verified inliers: same facade {same}, its doppelganger {copy}, an unrelated facade {unrelated}")
    assert same > 300
    assert copy > 0.7 * same
    assert unrelated < 0.1 * same


def test_two_zones_have_no_visual_overlap(two_zones_site):
    record, conf = load_site_record(two_zones_site)
    zone_images = {z: v["images"] for z, v in record["zones"].items()}
    assert len(zone_images["0"]) == len(zone_images["1"]) == 10
    seen = {
        z: {tuple(face) for s in stems for face in record["images"][s]["visible_faces"]}
        for z, stems in zone_images.items()
    }
    assert seen["0"] and seen["1"] and not seen["0"] & seen["1"]  # no building surface seen from both zones
    images = {s: sift(_gray(two_zones_site / "ground" / f"{s}.jpg")) for s in record["images"]}
    cross = [verified_inliers(images[a], images[b]) for a, b in itertools.product(zone_images["0"], zone_images["1"])]
    within = [
        verified_inliers(images[a], images[b])
        for stems in zone_images.values()
        for a, b in zip(stems, stems[1:], strict=False)
    ]
    strict = [n >= 30 and ratio >= 0.6 for n, ratio in cross]
    largest = max(n for n, _ in cross)
    print(f"cross-zone pairs: {len(cross)}, largest inlier count {largest}, passing strict: {sum(strict)}")
    assert not any(strict)
    assert np.median([n for n, _ in within]) > 100  # neighbours within a zone do match


@pytest.mark.slow
def test_colmap_reconstructs_a_40_image_campus_path(tmp_path):
    """Real COLMAP on half the campus loop (no doppelganger pair in view), the three devices' cameras as the
    reference states them: >= 95% registered, <= 0.10 m."""
    import pycolmap

    site = synthesize_site(SynthConfig(scenario="campus", n_images=40, loop_fraction=0.45, seed=0), tmp_path / "site")
    record, _ = load_site_record(site)
    pycolmap.logging.minloglevel = 2
    db = tmp_path / "database.db"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 2
    for device in range(len(record["devices"])):
        # each device's camera as the reference JSON states it, turned into COLMAP's pixel convention by satsfm
        names = sorted(f"{s}.jpg" for s, im in record["images"].items() if im["device"] == device)
        spec = CameraSpec.from_wriva(read_metadata(site / "reference" / f"{names[0][:-4]}.json").intrinsics)
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = spec.model
        reader.camera_params = ",".join(map(str, spec.params))
        pycolmap.extract_features(db, site / "ground", image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=extraction,
                                  device=pycolmap.Device.cpu)  # fmt: skip
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.max_num_trials = 1000
    pycolmap.match_exhaustive(db, verification_options=verification, device=pycolmap.Device.cpu)
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.num_threads, mapping.random_seed = 2, 0
    models = pycolmap.incremental_mapping(db, site / "ground", tmp_path / "sparse", options=mapping)
    rec = max(models.values(), key=lambda r: r.num_reg_images())
    ids = list(rec.reg_image_ids())
    src = np.array([rec.image(i).projection_center() for i in ids])
    tgt = np.array([record["images"][Path(rec.image(i).name).stem]["center_grid_m"] for i in ids])
    sim = pycolmap.estimate_sim3d(src, tgt)
    error = np.linalg.norm(src @ sim.rotation.matrix().T * sim.scale + sim.translation - tgt, axis=1)
    print(f"COLMAP: {len(ids)}/40 registered, centre error median {np.median(error):.3f} m, max {error.max():.3f} m")
    assert len(ids) >= 38
    assert np.median(error) <= 0.10
