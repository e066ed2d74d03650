import dataclasses

import cv2
import numpy as np

from satsfm.crossview.backends import Query, make_backend
from satsfm.crossview.classical import ClassicalConfig
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.pipeline import search_area
from satsfm.crossview.vanishing import vertical_from_segments, vertical_segments
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu, pitch_roll_from_up
from satsfm.io.site import load_site
from satsfm.io.wriva import read_metadata


def test_the_vertical_vanishing_point_gives_the_pitch_and_roll_of_campus_views(campus_walk):
    site = load_site(campus_walk)
    pitch_errors, roll_errors = [], []
    for path in site.image_paths:
        meta = read_metadata(site.reference_paths[path.stem])
        _, pitch, roll = heading_pitch_roll_from_cam_from_enu(meta.extrinsics.cam_from_enu())
        k = meta.intrinsics  # the segments are straight in the undistorted image
        gray = cv2.undistort(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), k.camera_matrix, k.opencv_distortion())
        found = vertical_from_segments(*vertical_segments(gray, k.camera_matrix), np.random.default_rng(0))
        if found is not None:
            pitch_est, roll_est = pitch_roll_from_up(found)
            pitch_errors.append(abs(pitch_est - pitch))
            roll_errors.append(abs(roll_est - roll))
    print(f"\n{len(pitch_errors)} of {len(site.image_paths)} found; pitch error median "
          f"{np.median(pitch_errors):.2f} deg, max {max(pitch_errors):.2f}; roll median "
          f"{np.median(roll_errors):.2f}")  # fmt: skip
    assert len(pitch_errors) >= 0.6 * len(site.image_paths)  # 10 of 14: the others see too few verticals
    assert np.median(pitch_errors) <= 0.5 and np.median(roll_errors) <= 0.5


def test_an_image_without_vertical_lines_gives_no_estimate():
    rng = np.random.default_rng(0)
    gray = cv2.GaussianBlur(rng.uniform(0, 255, (480, 640)).astype(np.uint8), (0, 0), 3)  # texture, no lines
    stripes = np.repeat((np.arange(480) // 40 % 2 * 200).astype(np.uint8)[:, None], 640, axis=1)  # horizontal
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    assert vertical_from_segments(*vertical_segments(gray, K), rng) is None
    assert vertical_from_segments(*vertical_segments(stripes, K), rng) is None


def test_without_sfm_the_vanishing_point_localizes_views_the_pitch_search_misses(campus_walk):
    site = load_site(campus_walk)
    area = search_area(site, CrossviewConfig())
    within = {}
    for vanishing_point in (True, False):
        backend = make_backend(CrossviewConfig(classical=ClassicalConfig(vanishing_point=vanishing_point)))
        errors_m = []
        for path in site.image_paths:
            meta = read_metadata(site.reference_paths[path.stem])
            top = backend.localize(Query(path.stem, path, meta.intrinsics), area).hypotheses[0]
            east, north, _ = area.frame.enu_from_lla(meta.extrinsics.lat_deg, meta.extrinsics.lon_deg, 0.0)
            errors_m.append(np.hypot(top.east_m - east, top.north_m - north))
        within[vanishing_point] = int(np.sum(np.array(errors_m) < 5.0))
    print(f"\ntop-1 within 5 m: vanishing point {within[True]}, pitch search {within[False]}")
    assert within[True] >= 6 and within[True] >= within[False] + 3  # measured: 7 against 2


def test_the_learned_backend_takes_a_loose_vanishing_point_where_the_strict_one_is_not_found(tmp_path):
    from satsfm.crossview.classical.view import pinhole
    from satsfm.learned.backend import query_view
    from satsfm.learned.config import LearnedConfig

    conf = LearnedConfig()
    K = pinhole(640, 480, conf.unknown_hfov_deg)  # the camera an image without intrinsics is given
    pitch = np.radians(-5.0)
    vanishing = K @ np.array([0.0, -np.cos(pitch), np.sin(pitch)])  # world up, camera axes: below the image
    vanishing_px = vanishing[:2] / vanishing[2]
    image = np.full((480, 640, 3), 90, np.uint8)
    for x in (60.0, 580.0):  # two poles: about six segments, fewer than the strict search's eight
        base = np.array([x, 420.0])
        top = base - (vanishing_px - base) / np.linalg.norm(vanishing_px - base) * 300
        cv2.line(image, tuple(np.round(base).astype(int)), tuple(np.round(top).astype(int)), (230, 230, 230), 9)
    path = tmp_path / "poles.png"
    cv2.imwrite(str(path), image)
    query = Query(path.stem, path, None)
    strict = dataclasses.replace(conf, loose_vanishing_min_inliers=8, loose_vanishing_max_error_deg=0.5)
    strict_view, view = query_view(query, strict, 0), query_view(query, conf, 0)
    assert strict_view is not None and view is not None
    assert strict_view.pitch_deg == conf.pitch_deg  # not found: the assumed pitch
    assert any("loose vertical vanishing point" in note for note in view.notes)
    assert abs(view.pitch_deg - -5.0) <= 0.3 and abs(view.roll_deg) <= 0.3
