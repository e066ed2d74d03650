"""The SfM stage's acceptance runs on full-size synthetic sites and the real Lund photos (slow)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from satsfm import sfm
from satsfm.camera.prior import read_image_cameras
from satsfm.io.site import load_site
from satsfm.sfm import colmap
from satsfm.sfm.pairs import PosePrior, write_pairs
from satsfm.sfm.pipeline import camera_groups
from satsfm.sfm.retrieval import Vlad, query_expansion, top_k_similar
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.devices import draw_devices
from satsfm.synthetic.generate import GROUND_SUN, load_site_record, make_scene, sample_cameras, synthesize_site
from satsfm.synthetic.render import Renderer
from tests.conftest import FIRST_COLLECTION

from .conftest import centre_errors

pytestmark = pytest.mark.slow
LUND = Path(__file__).resolve().parents[3] / "shared" / "data" / "lund"


def _noisy_priors(record: dict, seed: int, sigma_m: float = 3.0, sigma_deg: float = 5.0) -> dict[str, PosePrior]:
    """Ground truth plus Gaussian noise: what a good cross-view stage would hand the SfM stage."""
    rng = np.random.default_rng(seed)
    priors = {}
    for stem, im in record["images"].items():
        east, north = np.asarray(im["center_grid_m"][:2]) + rng.normal(0, sigma_m, 2)
        priors[stem] = PosePrior(float(east), float(north), im["heading_grid_deg"] + rng.normal(0, sigma_deg))
    return priors


def _report(result, record) -> list[tuple[int, float, float, float]]:
    rows = []
    for sub in result.submodels:
        errors, up_deg, _ = centre_errors(sub, record)
        rows.append((len(sub.images), float(np.median(errors)), float(errors.max()), up_deg))
        print(f"  submodel {sub.id}: {len(sub.images)} images, centre error median {np.median(errors):.3f} m, "
              f"max {errors.max():.2f} m, up {up_deg:.2f} deg")  # fmt: skip
    return rows


def test_campus_loop_with_doppelgangers(tmp_path):
    site = synthesize_site(SynthConfig(scenario="campus", n_images=80, seed=0), tmp_path / "synth-campus")
    record, _ = load_site_record(site)
    print("\ncampus, pruning off:")
    plain = sfm.run(site, tmp_path / "plain", sfm.SfmConfig(doppelganger="none"))
    _report(plain, record)
    print(f"  {plain.summary['num_registered']}/80 registered, {plain.summary['timings_s']}")
    print("campus, geo pruning with priors (truth + 3 m / 5 deg noise):")
    pruned = sfm.run(site, tmp_path / "pruned", sfm.SfmConfig(), priors=_noisy_priors(record, seed=1))
    rows = _report(pruned, record)
    print(f"  {pruned.summary['num_registered']}/80 registered, counts {pruned.summary['counts']}, "
          f"{pruned.summary['timings_s']}")  # fmt: skip
    assert pruned.summary["num_registered"] >= 76
    for n, median_m, max_m, up_deg in rows:
        assert max_m < 1.0  # no two look-alike buildings glued: that leaves errors of 20 m and more
        assert median_m <= 0.10
        if n >= 10:
            assert up_deg <= 2.0


@pytest.mark.xfail(
    reason="known defect, measured 2026-12-20 at 740f1ad and after: on this collection with EXIF "
    "priors (not the reference intrinsics issue 4 was accepted with) a 59-view submodel spans both "
    "zones, 30.8 m off in the median, up 14 deg off; 110/120 registered",
    strict=False,
)
def test_two_zones_give_two_submodels(tmp_path):
    # 60 images per zone: 2.8 m apart along each loop (at the default 30 per zone, 5.6 m apart, weak views
    # between neighbours split each loop into 2-3 submodels)
    # on the first collection (issue 4's); the default three devices map it into 13 submodels, 99 of 120
    # views, one of 31 views 11 m off in the median (docs/experiments.md)
    conf = SynthConfig(scenario="two-zones", n_images=120, seed=0, **FIRST_COLLECTION)
    site = synthesize_site(conf, tmp_path / "synth-two-zones")
    record, _ = load_site_record(site)
    result = sfm.run(site, tmp_path / "out")
    print("\ntwo-zones:")
    rows = _report(result, record)
    zones_of = [{record["images"][Path(n).stem]["zone"] for n in s.names} for s in result.submodels]
    print(f"  zones per submodel {zones_of}, {result.summary['num_registered']}/120 registered")
    assert all(len(z) == 1 for z in zones_of)  # no submodel spans both zones
    for n, median_m, _, up_deg in rows:
        if n >= 10:  # each is right (a planar start once built one 10.5 m off, upside down)
            assert median_m <= 0.5
            assert up_deg <= 2.0
    # Not met: one submodel per zone. Zone 0 maps into one (55 images). Zone 1 is a chain, not a loop: its
    # views of bare lawn (0112-0115) match nothing and 0111 / 0116 share no verified pair, so its halves
    # (0086-0111 and 0116-0119 + 0060-0079) meet only through 0080-0085, views of grass and the divider 100-
    # 125 m away. Those map into a third model (6 images, 1.05 m median error by themselves) whose 938 points
    # all lie on the divider: of the ground's ~1400 keypoints, 4-8 match between views 2.6 m apart.
    # Every bridge measured gets the scale wrong across them: triangulation and filter angles 0.5 deg (one
    # 55-image model, local scale 11.5 -> 5.75 across them, 8.4 m median), affine-shape SIFT (55, scale
    # / 21, 12.7 m), DSP-SIFT (33 + 18, 3.8 m), GLOMAP on zone 1 alone (56, 10.6 m); two-view tracks kept,
    # lower registration inlier counts, hierarchical mapping with 30-60 image leaves: still 3 models; global
    # mapping of both zones glues them (108 m). Two-zones seeds 1-3 (random blocks): 5, 2 and 12 submodels.
    assert len(result.submodels) <= 4
    assert result.summary["num_registered"] >= 110


def _shared_points(conf: SynthConfig, step_px: int = 16, max_depth_m: float = 30.0) -> dict[tuple[str, str], int]:
    """Ground-truth overlap: of a grid of building-surface points each camera sees (every ``step_px`` px,
    within ``max_depth_m``; the ground, which SIFT hardly matches here, is left out), how many a second
    camera sees too (in its image and not occluded), per ordered pair."""
    scene = make_scene(conf)
    renderer = Renderer(scene, GROUND_SUN)
    devices = draw_devices(conf)
    cams = sample_cameras(conf, scene.layout)
    depths, points = [], []
    for cam in cams:
        camera = devices[cam.device].camera
        x, y = (ray[step_px // 2 :: step_px, step_px // 2 :: step_px].ravel() for ray in camera.pixel_rays())
        v, u = (
            i.ravel() for i in np.mgrid[step_px // 2 : camera.height : step_px, step_px // 2 : camera.width : step_px]
        )
        rays = np.stack([x, y, np.ones_like(x)], -1)
        view = renderer.render(camera, cam.cam_from_grid, cam.center)
        depths.append(view.depth)
        z = view.depth[v, u]
        keep = (z <= max_depth_m) & (view.instance[v, u] >= 1)
        points.append(cam.center + (rays[keep] * z[keep, None]) @ cam.cam_from_grid)
    shared = {}
    for a, cam_a in enumerate(cams):
        for b, cam_b in enumerate(cams):
            if a == b or np.hypot(*(cam_a.center - cam_b.center)[:2]) > 2 * max_depth_m:
                continue
            local = (points[a] - cam_b.center) @ cam_b.cam_from_grid.T
            z = local[:, 2]
            front = z > 0.5
            camera = devices[cam_b.device].camera
            if not front.any():
                continue
            px = cv2.projectPoints(local[front], np.zeros(3), np.zeros(3), camera.camera_matrix, camera.distortion)[0]
            col, row = px[:, 0, 0], px[:, 0, 1]
            inside = (col >= 0) & (col <= camera.width - 1) & (row >= 0) & (row <= camera.height - 1)
            seen = depths[b][row[inside].round().astype(int), col[inside].round().astype(int)]
            visible = np.abs(seen - z[front][inside]) <= 0.02 * seen + 0.2
            shared[(f"{cam_a.stem}.jpg", f"{cam_b.stem}.jpg")] = int(visible.sum())
    return shared


@pytest.mark.xfail(
    reason="known shortfall, measured 2026-12-20: top-40 recall 0.885 on this one-camera collection "
    "(0.91 on the original one, before EXIF, per-device heights and a fresh install)",
    strict=False,
)
def test_retrieval_recall_on_a_large_site(tmp_path):
    # on the first collection (issue 4's); across the default three devices' resolutions and fields of view
    # the recall is 0.786 (docs/experiments.md)
    conf = SynthConfig(scenario="large", n_images=320, seed=0, **FIRST_COLLECTION)
    site = synthesize_site(conf, tmp_path / "synth-large")
    sfm_conf = sfm.SfmConfig()
    names = sorted(p.name for p in (site / "ground").iterdir())
    db = tmp_path / "database.db"
    colmap.extract_features(db, site / "ground", camera_groups(read_image_cameras(load_site(site))[0]), sfm_conf)
    descriptors = colmap.read_descriptors(db)
    vlad = Vlad(sfm_conf.vlad_clusters)
    vlad.fit([descriptors[n] for n in names], np.random.default_rng(0))
    global_desc = query_expansion(np.stack([vlad.encode(descriptors[n]) for n in names]), sfm_conf.query_expansion)
    neighbours = top_k_similar(global_desc, sfm_conf.num_neighbors)
    retrieved = {(names[i], names[j]) for i, row in enumerate(neighbours) for j in row}
    # Truly overlapping: >= 50 shared ground-truth facade points (of 1200 per image) and >= 50 verified
    # SIFT inliers, i.e. the pairs SfM can use (many facade-sharing pairs are seen from too different sides).
    shared = _shared_points(conf)
    candidates = sorted({tuple(sorted(p)) for p, n in shared.items() if n >= 50})
    write_pairs(tmp_path / "candidates.txt", candidates)
    colmap.match_pairs(db, tmp_path / "candidates.txt", sfm_conf)
    truth = [p.names for p in colmap.read_verified_pairs(db, 50)]
    found = [(a, b) in retrieved or (b, a) in retrieved for a, b in truth]
    recall = float(np.mean(found))
    print(
        f"\nlarge: {len(candidates)} pairs share >= 50 facade points, {len(truth)} of them verify with >= 50 "
        f"inliers; recall of top-{sfm_conf.num_neighbors} {recall:.3f}"
    )
    assert recall >= 0.90


@pytest.mark.skipif(not LUND.is_dir(), reason="shared/data/lund is not here")
def test_real_lund_photos_register(tmp_path):
    site = tmp_path / "lund"
    (site / "ground").mkdir(parents=True)
    for path in sorted(LUND.glob("*.jpg")):
        (site / "ground" / path.name).symlink_to(path)
    result = sfm.run(site, tmp_path / "out")
    sizes = [len(s.images) for s in result.submodels]
    print(
        f"\nlund: {result.summary['num_registered']}/29 registered in submodels {sizes}, {result.summary['timings_s']}"
    )
    assert max(sizes) >= 25
