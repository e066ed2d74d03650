"""The classical matcher recovers a camera on flat textured ground exactly, whatever the heading."""

import cv2
import numpy as np
import pytest

from satsfm.crossview.backends import Query, SearchArea, make_backend
from satsfm.crossview.bev import ground_mask
from satsfm.crossview.tiling import site_frame, tile_raster
from satsfm.geo.angles import angle_diff_deg
from satsfm.geo.raster import GeoRaster
from satsfm.geo.utm import meridian_convergence_deg
from satsfm.io.wriva import WrivaIntrinsics

from .test_bev import _ground_image

K = np.array([[457.0, 0, 319.5], [0, 457.0, 239.5], [0, 0, 1]])


@pytest.fixture(scope="module")
def plane(tmp_path_factory):
    """A smooth random texture on [-40, 40]^2 m: 0.1 m for the camera, a 0.5 m UTM ortho of it."""
    from tests.conftest import write_geotiff

    root = tmp_path_factory.mktemp("plane")
    rng = np.random.default_rng(5)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (800, 800)).astype(np.float32), (0, 0), 15.0)
    texture = np.clip((texture - texture.mean()) * 3 + 128, 0, 255)
    px_from_xy = np.array([[10.0, 0, 399.5], [0, -10.0, 399.5]])
    ortho = cv2.resize(texture, (160, 160), interpolation=cv2.INTER_AREA).astype(np.uint8)
    write_geotiff(root / "maxar" / "r.tif", ortho[None], crs="EPSG:32618", origin_xy=(336000.0, 4336040.0),
                  pixel_size=0.5)  # fmt: skip
    raster = GeoRaster(root / "maxar" / "r.tif")
    frame = site_frame([raster])
    return root, texture, px_from_xy, SearchArea(root, frame, (raster,), tuple(tile_raster(raster, 0, frame)))


@pytest.mark.parametrize(
    ("x_m", "y_m", "heading_deg", "pitch_deg"), [(3.0, -2.0, 0.0, -10.0), (-5.0, 6.0, 127.0, -6.0)]
)
def test_classical_recovers_the_pose_on_flat_ground(plane, tmp_path, x_m, y_m, heading_deg, pitch_deg):
    root, texture, px_from_xy, area = plane
    rgb = np.repeat(_ground_image(texture, px_from_xy, (x_m, y_m), heading_deg, pitch_deg, 0.0, 1.6, K,
                                  (640, 480))[..., None], 3, axis=2)  # fmt: skip
    path = tmp_path / "g.png"
    cv2.imwrite(str(path), np.clip(rgb, 0, 255).astype(np.uint8))
    backend = make_backend("classical", top_k=3, pitch_candidates_deg=(pitch_deg - 2.0, pitch_deg, pitch_deg + 2.0))
    result = backend.localize(Query("g", path, WrivaIntrinsics(457.0, 457.0, 319.5, 239.5, 640, 480)), area)
    raster = area.rasters[0]
    lat, lon = raster.lat_lon_from_pixel(80 + x_m / 0.5, 80 - y_m / 0.5)
    east, north, _ = area.frame.enu_from_lla(lat, lon, 0.0)
    true_heading = heading_deg + meridian_convergence_deg(raster.crs, float(lat), float(lon))
    top = result.hypotheses[0]
    print(
        f"error {np.hypot(top.east_m - east, top.north_m - north):.2f} m, "
        f"{angle_diff_deg(top.heading_deg, true_heading):.2f} deg, score {top.score:.3f}, pitch {result.pitch_deg}"
    )
    assert np.hypot(top.east_m - east, top.north_m - north) < 0.5
    assert abs(angle_diff_deg(top.heading_deg, true_heading)) < 2.0
    assert result.pitch_deg == pitch_deg  # the pitch search picks the right candidate
    assert top.score > 0.95  # one hypothesis: the 80 m raster has no second place 10 m away
    assert result.status == "ok"


def test_unreadable_image_gets_a_flagged_fallback(plane, tmp_path):
    *_, area = plane
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not an image")
    result = make_backend("classical").localize(Query("bad", bad, None), area)
    assert result.status.startswith("fallback") and result.confidence == 0.0
    assert len(result.hypotheses) == 1 and result.hypotheses[0].backend == "fallback"


def test_ground_mask_keeps_the_ground_below_a_facade():
    image = np.zeros((120, 160, 3), np.uint8)
    image[:60] = (200, 120, 200)  # a pink facade
    image[60:] = (90, 90, 90)  # grey paving
    image[60:, 100:] = (40, 140, 40)  # and grass
    rng = np.random.default_rng(0)
    image = np.clip(image + rng.normal(0, 4, image.shape), 0, 255).astype(np.uint8)
    mask = ground_mask(image)
    assert mask[70:].mean() > 0.95 and mask[:50].mean() < 0.05


def test_a_wrong_pitch_costs_accuracy_that_the_pitch_search_recovers(plane, tmp_path):
    root, texture, px_from_xy, area = plane
    x_m, y_m, heading_deg, pitch_deg = -5.0, 6.0, 127.0, -6.0
    rgb = np.repeat(_ground_image(texture, px_from_xy, (x_m, y_m), heading_deg, pitch_deg, 0.0, 1.6, K,
                                  (640, 480))[..., None], 3, axis=2)  # fmt: skip
    path = tmp_path / "g.png"
    cv2.imwrite(str(path), np.clip(rgb, 0, 255).astype(np.uint8))
    raster = area.rasters[0]
    lat, lon = raster.lat_lon_from_pixel(80 + x_m / 0.5, 80 - y_m / 0.5)
    east, north, _ = area.frame.enu_from_lla(lat, lon, 0.0)
    query = Query("g", path, WrivaIntrinsics(457.0, 457.0, 319.5, 239.5, 640, 480))
    errors = {}
    for label, candidates in (("2 deg wrong", (pitch_deg - 2.0,)), ("searched", (-10.0, -8.0, -6.0, -4.0))):
        top = make_backend("classical", pitch_candidates_deg=candidates).localize(query, area).hypotheses[0]
        errors[label] = float(np.hypot(top.east_m - east, top.north_m - north))
    print(f"pitch 2 deg wrong: {errors['2 deg wrong']:.2f} m; searched over 4 pitches: {errors['searched']:.2f} m")
    assert errors["searched"] < 0.5 and errors["searched"] < errors["2 deg wrong"]
