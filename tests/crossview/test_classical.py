"""The classical matcher recovers a camera on flat textured ground (grass and paving) exactly, whatever the
heading; its ground mask keeps the ground below a facade; the ground map finds views that see little ground."""

import cv2
import numpy as np
import pytest

from satsfm.crossview.backends import Query, SearchArea, make_backend
from satsfm.crossview.bev import BevGrid, ground_mask, ground_to_bev, masked_ncc
from satsfm.crossview.classical import ClassicalConfig
from satsfm.crossview.classical.features import radius_px
from satsfm.crossview.classical.ncc import Spectra, Template, quarter_turns
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.pipeline import search_area
from satsfm.crossview.tiling import site_frame, tile_raster
from satsfm.geo.angles import angle_diff_deg
from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll
from satsfm.geo.raster import GeoRaster
from satsfm.geo.utm import meridian_convergence_deg
from satsfm.io.site import load_site
from satsfm.io.wriva import WrivaIntrinsics, read_metadata
from tests.conftest import undistorted

from .test_bev import _ground_image

K = np.array([[457.0, 0, 319.5], [0, 457.0, 239.5], [0, 0, 1]])


GRASS_RGB, PAVING_RGB = np.array([60.0, 140.0, 50.0]), np.array([150.0, 140.0, 130.0])


def _plane_site(root, blend, px_from_xy):
    """A site of flat ground blending grass and paving by ``blend`` ((n, n) at 0.1 m, centred on the
    origin): the RGB texture for the camera, a 0.5 m UTM ortho of it, the search area."""
    from tests.conftest import write_geotiff

    texture = (blend[..., None] * GRASS_RGB + (1 - blend[..., None]) * PAVING_RGB).astype(np.float32)
    n = blend.shape[0] // 5
    ortho = cv2.resize(texture, (n, n), interpolation=cv2.INTER_AREA).astype(np.uint8)
    write_geotiff(root / "maxar" / "r.tif", np.moveaxis(ortho, -1, 0), crs="EPSG:32618",
                  origin_xy=(336000.0, 4336000.0 + n / 4), pixel_size=0.5)  # fmt: skip
    raster = GeoRaster(root / "maxar" / "r.tif")
    frame = site_frame([raster])
    return root, texture, px_from_xy, SearchArea(root, frame, (raster,), tuple(tile_raster(raster, 0, frame)))


def patches_plane(root):
    """Grass and paving in smooth random patches on [-40, 40]^2 m: ``_plane_site``'s tuple."""
    rng = np.random.default_rng(5)
    blend = cv2.GaussianBlur(rng.uniform(0, 1, (800, 800)).astype(np.float32), (0, 0), 15.0)
    blend = np.clip((blend - blend.mean()) / (4 * blend.std()) + 0.5, 0, 1)  # std 0.25
    return _plane_site(root, blend, np.array([[10.0, 0, 399.5], [0, -10.0, 399.5]]))


@pytest.fixture(scope="module")
def plane(tmp_path_factory):
    return patches_plane(tmp_path_factory.mktemp("plane"))


@pytest.fixture(scope="module")
def repeated_plane(tmp_path_factory):
    """[-80, 80]^2 m of paths every 20 m one way and 20 m apart the other (every place has look-alikes at
    20 m steps), and over them a faint texture (std 0.06 of the blend) that tells them apart."""
    rng = np.random.default_rng(7)
    d = (np.arange(1600) + 0.5) * 0.1 - 80.0
    paths = (np.sin(2 * np.pi * d / 20.0)[None, :] > 0) | (np.sin(2 * np.pi * d / 20.0)[:, None] > 0.6)
    texture = cv2.GaussianBlur(rng.standard_normal((1600, 1600)).astype(np.float32), (0, 0), 6.0)
    blend = cv2.GaussianBlur(paths.astype(np.float32), (0, 0), 3.0) * 0.6 + 0.2 + 0.06 * texture / texture.std()
    root = tmp_path_factory.mktemp("repeated")
    return _plane_site(root, np.clip(blend, 0, 1), np.array([[10.0, 0, 799.5], [0, -10.0, 799.5]]))


def _photo(plane, tmp_path, x_m, y_m, heading_deg, pitch_deg):
    """A 640x480 view of the plane from (x_m, y_m) written as PNG; its path and true ENU east, north, lat, lon."""
    root, texture, px_from_xy, area = plane
    rgb = _ground_image(texture, px_from_xy, (x_m, y_m), heading_deg, pitch_deg, 0.0, 1.6, K, (640, 480))
    path = tmp_path / "g.png"
    cv2.imwrite(str(path), cv2.cvtColor(np.clip(rgb, 0, 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
    raster = area.rasters[0]
    lat, lon = raster.lat_lon_from_pixel(raster.width / 2 + x_m / 0.5, raster.height / 2 - y_m / 0.5)
    east, north, _ = area.frame.enu_from_lla(lat, lon, 0.0)
    return path, east, north, lat, lon


@pytest.mark.parametrize(
    ("x_m", "y_m", "heading_deg", "pitch_deg"), [(3.0, -2.0, 0.0, -10.0), (-5.0, 6.0, 127.0, -6.0)]
)
def test_classical_recovers_the_pose_on_flat_ground(plane, tmp_path, x_m, y_m, heading_deg, pitch_deg):
    area = plane[-1]
    path, east, north, lat, lon = _photo(plane, tmp_path, x_m, y_m, heading_deg, pitch_deg)
    candidates = (pitch_deg - 2.0, pitch_deg, pitch_deg + 2.0)
    backend = make_backend(CrossviewConfig(top_k=3, classical=ClassicalConfig(pitch_candidates_deg=candidates)))
    result = backend.localize(Query("g", path, WrivaIntrinsics(457.0, 457.0, 319.5, 239.5, 640, 480)), area)
    raster = area.rasters[0]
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
    assert result.status == "pitch searched (no SfM gravity, no vertical vanishing point)"  # flat ground: no lines


@pytest.mark.parametrize(("x_m", "y_m", "heading_deg"), [(3.0, -2.0, 80.0), (12.0, 20.0, 35.0)])
def test_the_highpass_channel_tells_a_repeated_layout_apart(repeated_plane, tmp_path, x_m, y_m, heading_deg):
    """Where the paths repeat, the layout alone leaves the right place barely ahead of its look-alikes;
    correlating the texture too (the high-pass channel, the default) doubles the lead. Measured: lead
    (top-1 confidence) 0.036 -> 0.073 and 0.037 -> 0.083."""
    area = repeated_plane[-1]
    path, east, north, _, _ = _photo(repeated_plane, tmp_path, x_m, y_m, heading_deg, -8.0)
    query = Query("g", path, WrivaIntrinsics(457.0, 457.0, 319.5, 239.5, 640, 480))
    confidence = {}
    for sigma_m in (0.0, 2.5):
        classical = ClassicalConfig(pitch_candidates_deg=(-8.0,), highpass_sigma_m=sigma_m)
        result = make_backend(CrossviewConfig(top_k=3, classical=classical)).localize(query, area)
        top = result.hypotheses[0]
        assert np.hypot(top.east_m - east, top.north_m - north) < 0.5
        assert min(np.hypot(h.east_m - east, h.north_m - north) for h in result.hypotheses[1:]) > 10.0
        confidence[sigma_m] = result.confidence
    print(f"lead of the right place: layout only {confidence[0.0]:.3f}, with the texture {confidence[2.5]:.3f}")
    assert confidence[2.5] >= 1.8 * confidence[0.0]


def test_a_camera_held_low_is_placed_where_it_stood_at_its_measured_height(plane, tmp_path):
    """A view taken 1.25 m above the ground: at the 1.6 m prior its ground-plane view is stretched and the
    top-1 lands behind the camera along its view; given the height (``Query.camera_height_m``, as an
    aligned SfM model measures it) it lands on it, and the status says where the height came from."""
    area = plane[-1]
    heading_deg = 40.0
    root, texture, px_from_xy, _ = plane
    rgb = _ground_image(texture, px_from_xy, (3.0, -2.0), heading_deg, -8.0, 0.0, 1.25, K, (640, 480))
    path = tmp_path / "low.png"
    cv2.imwrite(str(path), cv2.cvtColor(np.clip(rgb, 0, 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
    raster = area.rasters[0]
    lat, lon = raster.lat_lon_from_pixel(raster.width / 2 + 3.0 / 0.5, raster.height / 2 + 2.0 / 0.5)
    east, north, _ = area.frame.enu_from_lla(lat, lon, 0.0)
    true_heading = heading_deg + meridian_convergence_deg(raster.crs, float(lat), float(lon))
    view = np.array([np.sin(np.radians(true_heading)), np.cos(np.radians(true_heading))])
    backend = make_backend(CrossviewConfig(top_k=1, classical=ClassicalConfig(pitch_candidates_deg=(-8.0,))))
    camera = WrivaIntrinsics(457.0, 457.0, 319.5, 239.5, 640, 480)
    along_m, error_m = {}, {}
    for height_m in (None, 1.25):
        result = backend.localize(Query("low", path, camera, camera_height_m=height_m), area)
        top = result.hypotheses[0]
        offset = np.array([top.east_m - east, top.north_m - north])
        along_m[height_m], error_m[height_m] = float(offset @ view), float(np.hypot(*offset))
        assert ("1.25 m above the ground, as its aligned SfM model measured it" in result.status) == (height_m == 1.25)
    print(f"along the view: prior {along_m[None]:+.2f} m, measured height {along_m[1.25]:+.2f} m")
    assert along_m[None] < -0.5 and error_m[1.25] < 0.3


def test_unreadable_image_gets_a_flagged_fallback(plane, tmp_path):
    *_, area = plane
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not an image")
    result = make_backend(CrossviewConfig()).localize(Query("bad", bad, None), area)
    assert result.status.startswith("fallback") and result.confidence == 0.0
    assert len(result.hypotheses) == 1 and result.hypotheses[0].backend == "fallback"


def test_ground_mask_keeps_the_ground_below_a_facade():
    """A pink facade reaching 10 rows below the horizon (row 60 at pitch 0), grey paving at the camera's
    feet, and grass the bottom rows never show: the facade is cut at its base, the grass kept."""
    image = np.zeros((120, 160, 3), np.uint8)
    image[:70] = (200, 120, 200)  # the facade (BGR)
    image[70:] = (90, 90, 90)  # paving
    image[70:95, 100:] = (40, 140, 40)  # grass, not in the bottom rows
    rng = np.random.default_rng(0)
    image = np.clip(image + rng.normal(0, 4, image.shape), 0, 255).astype(np.uint8)
    K_small = np.array([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]])
    mask = ground_mask(image, K_small, 0.0, 0.0)
    assert mask[72:].mean() > 0.95
    assert mask[:68].mean() < 0.02


def test_the_texture_cue_makes_the_ground_mask_more_precise_on_campus_views(campus_walk):
    """Against the renderer's ground, in the coarse BEV the matcher uses (1 m cells out to 40 m), over the
    14 campus-walk views at their true pitch and roll: colour alone 0.929 / 0.996 (precision / recall),
    with the texture's anisotropy 0.976 / 0.998."""
    from satsfm.synthetic.devices import camera_of_image
    from satsfm.synthetic.generate import GROUND_SUN, load_site_record, make_scene
    from satsfm.synthetic.render import INSTANCE_GROUND, Renderer

    record, conf = load_site_record(campus_walk)
    renderer = Renderer(make_scene(conf), GROUND_SUN)
    grid = BevGrid(30.0, 3.0, 40.0, 1.0)
    counts = {0.0: np.zeros(3), 1.0: np.zeros(3)}  # true, false, missed ground cells
    for stem, im in record["images"].items():
        camera = camera_of_image(record, stem)
        image = undistorted(cv2.imread(str(campus_walk / "ground" / f"{stem}.jpg")), camera)
        cam_from_grid = cam_from_enu_from_heading_pitch_roll(im["heading_grid_deg"], im["pitch_deg"], im["roll_deg"])
        rendered = renderer.render(camera, cam_from_grid, np.array(im["center_grid_m"])).instance == INSTANCE_GROUND
        truth = undistorted(rendered.astype(np.uint8), camera) > 0
        args = (camera.camera_matrix, im["pitch_deg"], im["roll_deg"], im["center_grid_m"][2], grid)
        truth_bev, inside = ground_to_bev(truth.astype(np.float32), *args)
        truth_bev = inside & (truth_bev > 0.5)
        for weight, c in counts.items():
            mask = ground_mask(image, camera.camera_matrix, im["pitch_deg"], im["roll_deg"], texture_weight=weight)
            mask_bev = inside & (ground_to_bev(mask.astype(np.float32), *args)[0] > 0.5)
            c += [(mask_bev & truth_bev).sum(), (mask_bev & ~truth_bev).sum(), (~mask_bev & truth_bev).sum()]
    precision = {w: c[0] / (c[0] + c[1]) for w, c in counts.items()}
    recall = {w: c[0] / (c[0] + c[2]) for w, c in counts.items()}
    print(f"BEV ground cells, precision / recall: colour {precision[0.0]:.3f} / {recall[0.0]:.3f}, with the texture "
          f"{precision[1.0]:.3f} / {recall[1.0]:.3f}")  # fmt: skip
    assert precision[1.0] >= 0.96 and precision[1.0] >= precision[0.0] + 0.03
    assert recall[1.0] >= 0.99


def test_a_wrong_pitch_costs_accuracy_that_the_pitch_search_recovers(plane, tmp_path):
    area, pitch_deg = plane[-1], -6.0
    path, east, north, _, _ = _photo(plane, tmp_path, -5.0, 6.0, 127.0, pitch_deg)
    query = Query("g", path, WrivaIntrinsics(457.0, 457.0, 319.5, 239.5, 640, 480))
    errors = {}
    for label, candidates in (("2 deg wrong", (pitch_deg - 2.0,)), ("searched", (-10.0, -8.0, -6.0, -4.0))):
        backend = make_backend(CrossviewConfig(classical=ClassicalConfig(pitch_candidates_deg=candidates)))
        top = backend.localize(query, area).hypotheses[0]
        errors[label] = float(np.hypot(top.east_m - east, top.north_m - north))
    print(f"pitch 2 deg wrong: {errors['2 deg wrong']:.2f} m; searched over 4 pitches: {errors['searched']:.2f} m")
    assert errors["searched"] < 0.5 and errors["searched"] < errors["2 deg wrong"]


def test_sfm_gravity_a_little_off_is_refined(plane, tmp_path):
    """Given an SfM pitch 0.4 deg off, the coarse and fine pitch offsets come back near the true pitch,
    and the position with them; without the offsets the far ground lands metres off."""
    area, pitch_deg = plane[-1], -6.0
    path, east, north, _, _ = _photo(plane, tmp_path, -5.0, 6.0, 127.0, pitch_deg)
    query = Query(
        "g", path, WrivaIntrinsics(457.0, 457.0, 319.5, 239.5, 640, 480), "calibration", (pitch_deg + 0.4, 0.0)
    )
    errors, pitches = {}, {}
    for label, offsets in (("refined", {}), ("fixed", {"gravity_pitch_offsets_deg": (0.0,),
                                                         "refine_pitch_offsets_deg": (0.0,)})):  # fmt: skip
        result = make_backend(CrossviewConfig(classical=ClassicalConfig(**offsets))).localize(query, area)
        top = result.hypotheses[0]
        errors[label], pitches[label] = float(np.hypot(top.east_m - east, top.north_m - north)), result.pitch_deg
    print(f"SfM pitch 0.4 deg off: refined {errors['refined']:.2f} m at pitch {pitches['refined']:.2f}, "
          f"fixed {errors['fixed']:.2f} m")  # fmt: skip
    assert abs(pitches["refined"] - pitch_deg) <= 0.15
    assert errors["refined"] < 1.0 and errors["refined"] < errors["fixed"]


def test_the_ground_map_localizes_views_that_see_little_ground(one_camera_walk):
    """Views of a facade close by see a strip of ground that fits along many buildings; matched after the
    others with their free space against the ground map those taught, they are found. (On the walk of the
    default three devices, without SfM, the views that teach are themselves mostly wrong: 2 of 8 waiting
    views found either way.)"""
    site = load_site(one_camera_walk)
    area = search_area(site, CrossviewConfig())
    queries, truth = [], {}
    for path in site.image_paths:
        meta = read_metadata(site.reference_paths[path.stem])
        queries.append(Query(path.stem, path, meta.intrinsics))
        truth[path.stem] = area.frame.enu_from_lla(meta.extrinsics.lat_deg, meta.extrinsics.lon_deg, 0.0)[:2]
    runs = {on: make_backend(CrossviewConfig(classical=ClassicalConfig(ground_map=on))).localize_all(queries, area)
            for on in (True, False)}  # fmt: skip
    waited = [stem for stem, r in runs[True].items() if "against the ground map of" in r.status]

    def within_5m(results, stems):
        tops = {s: results[s].hypotheses[0] for s in stems}
        return sum(np.hypot(t.east_m - truth[s][0], t.north_m - truth[s][1]) < 5.0 for s, t in tops.items())

    found = {on: within_5m(runs[on], waited) for on in (True, False)}
    print(f"\n{len(waited)} of {len(queries)} views waited for the ground map; within 5 m with it {found[True]}, "
          f"alone {found[False]}")  # fmt: skip
    assert len(waited) >= 4 and found[True] >= len(waited) - 1 and found[True] >= found[False] + 2  # 5 of 6 vs 3
    for stem in set(truth) - set(waited):  # the others are matched on their ground alone either way
        assert runs[True][stem].hypotheses == runs[False][stem].hypotheses


def test_the_fft_ncc_is_the_masked_ncc_at_every_placement():
    rng = np.random.default_rng(3)
    image = 50 * cv2.GaussianBlur(rng.normal(size=(2, 57, 51)).transpose(1, 2, 0), (0, 0), 2.0).transpose(2, 0, 1)
    r = 12
    spectra = Spectra.of(image.astype(np.float32), r)  # an FFT shape of odd sides, 81 x 75
    template = rng.normal(size=(2, 2 * r + 1, 2 * r + 1)).astype(np.float32)
    rows, cols = np.mgrid[-r : r + 1, -r : r + 1]
    mask = (rows < -1) & (np.abs(cols) <= -rows)  # a BEV's wedge ahead of the camera
    ncc = spectra.ncc(Template.of(template, mask))
    assert ncc.shape == (57, 51)
    for row, col in [(0, 0), (28, 25), (56, 50), (10, 40), (50, 5)]:  # at the edges: the reflected context
        window = spectra.image[:, row : row + 2 * r + 1, col : col + 2 * r + 1]
        direct = np.mean([masked_ncc(template[c], window[c], mask) for c in range(2)])
        assert ncc[row, col] == pytest.approx(direct, abs=1e-4)


def test_a_template_turned_by_quarter_turns_is_correlated_exactly():
    rng = np.random.default_rng(4)
    image = 50 * cv2.GaussianBlur(rng.normal(size=(2, 57, 51)).transpose(1, 2, 0), (0, 0), 2.0).transpose(2, 0, 1)
    r = 12
    spectra = Spectra.of(image.astype(np.float32), r)  # not square: a quarter turn swaps its sides
    template = rng.normal(size=(2, 2 * r + 1, 2 * r + 1)).astype(np.float32)
    rows, cols = np.mgrid[-r : r + 1, -r : r + 1]
    mask = (rows < -1) & (np.abs(cols) <= -rows) & (cols < 4)  # a wedge with no symmetry
    unturned = Template.of(template, mask)
    for q in range(1, 4):  # turned clockwise, as a heading 90 q deg on
        direct = spectra.ncc(Template.of(np.rot90(template, -q, axes=(1, 2)), np.rot90(mask, -q)))
        turned = spectra.ncc(unturned, q)
        assert turned.shape == direct.shape == (57, 51)
        assert np.abs(turned - direct).max() < 1e-5
        assert np.abs(turned - spectra.ncc(unturned)).max() > 0.1  # the turn matters


def test_headings_a_quarter_turn_apart_share_a_template():
    groups = dict(quarter_turns(np.arange(0.0, 360.0, 5.0)))
    assert len(groups) == 18 and groups[5.0] == [(1, 0), (19, 1), (37, 2), (55, 3)]
    assert quarter_turns([37.0, 38.0, 127.0, -53.0]) == [(37.0, [(0, 0), (2, 1), (3, 3)]), (38.0, [(1, 0)])]


def test_a_bev_with_a_stride_is_swept_at_every_other_heading_only():
    backend = make_backend(CrossviewConfig())
    rng = np.random.default_rng(5)
    image = cv2.GaussianBlur(rng.normal(size=(90, 90, 2)), (0, 0), 1.5).transpose(2, 0, 1).astype(np.float32)
    spectra = Spectra.of(image, radius_px(ClassicalConfig(), 1.0))
    bev = [(rng.normal(size=(2, 37, 60)).astype(np.float32), np.ones((37, 60), bool), None)]  # the 1 m BEV grid
    headings = np.arange(0.0, 360.0, 5.0)
    full, full_h, _ = backend._sweep(spectra, bev, headings, 1.0)
    strided, strided_h, _ = backend._sweep(spectra, bev, headings, 1.0, strides=[2])
    assert set(np.unique(strided_h)) <= set(headings[::2])
    assert np.mean(np.isin(full_h, headings[1::2])) > 0.3  # the headings left out win at many placements
    assert np.all(full >= strided) and np.mean(full > strided) > 0.3
