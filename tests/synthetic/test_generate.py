import json

import numpy as np
import pytest

from satsfm.errors import SatsfmError
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.geo.raster import GeoRaster
from satsfm.io.site import load_site
from satsfm.io.wriva import read_metadata
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.generate import load_site_record, synthesize_site


def test_site_layout_and_records(campus_site):
    site = load_site(campus_site, require_rasters=True)
    assert len(site.image_paths) == 10 and len(site.reference_paths) == 10 and len(site.raster_paths) == 1
    record, conf = load_site_record(campus_site)
    assert conf.scenario == "campus" and conf.seed == 3 and record["crs"] == "EPSG:32618"
    assert sorted(record["images"]) == list(site.stems)
    assert record["doppelganger_groups"] == [[0, 1], [2, 3]]
    meta = read_metadata(site.reference_paths[site.stems[0]])
    device = record["devices"][record["images"][site.stems[0]]["device"]]
    assert (meta.intrinsics.width, meta.intrinsics.cx, meta.intrinsics.k1) == (device["width"], device["cx"],
                                                                               device["k1"])  # fmt: skip
    assert meta.extra["calibration"] == "synthetic" and meta.fname == site.image_paths[0].name
    raster = GeoRaster(site.raster_paths[0])
    assert (raster.width, raster.height) == (240, 240) and raster.gsd_m == pytest.approx((0.5, 0.5), rel=1e-3)


def test_the_default_collection_has_several_devices_with_exif(campus_site):
    """Three devices (landscape, portrait, wide), each its own field of view, distortion and principal
    point, and EXIF in every JPEG from which the camera reader gets each device's focal length."""
    from PIL import Image

    from satsfm.camera.exif import exif_camera, focal_px_from_exif, hfov_deg

    record, conf = load_site_record(campus_site)
    devices = record["devices"]
    assert conf.cameras == len(devices) == 3
    assert devices[0]["width"] > devices[0]["height"] and devices[1]["width"] < devices[1]["height"]
    assert devices[2]["width"] / devices[2]["height"] == pytest.approx(16 / 9, rel=0.01)
    for d in devices:
        long_side = max(d["width"], d["height"])
        assert 50.0 <= hfov_deg(d["fx"], long_side) <= 85.0 and abs(d["k1"]) <= 0.1
        assert abs(d["cx"] - (d["width"] - 1) / 2) <= 0.03 * d["width"]
    heights = [im["center_grid_m"][2] for im in record["images"].values()]
    assert min(heights) >= 1.25 and max(heights) <= 1.95
    for path in sorted((campus_site / "ground").iterdir()):
        image = record["images"][path.stem]
        d = devices[image["device"]]
        with Image.open(path) as im:
            exif = exif_camera(im)
            assert im.size == (d["width"], d["height"])
        assert (exif.make, exif.model, exif.orientation) == (d["make"], d["model"], 1)
        assert exif.datetime_original.startswith("2025:03:14 ")
        focal_px, source, _ = focal_px_from_exif(exif, d["width"], d["height"])
        assert source == "exif-35mm" and focal_px == pytest.approx(d["fx"], rel=0.025)  # f35 is a whole mm


def test_exif_can_be_stripped_from_a_fraction_of_the_images(tmp_path):
    from PIL import Image

    conf = SynthConfig(n_images=20, half_extent_m=60.0, cameras=1, width=64, height=48, exif_strip_fraction=0.3)
    site = synthesize_site(conf, tmp_path / "site")
    record, _ = load_site_record(site)
    stripped = [stem for stem, im in record["images"].items() if not im["exif"]]
    assert 2 <= len(stripped) <= 10
    for stem, im in record["images"].items():
        with Image.open(site / "ground" / f"{stem}.jpg") as jpeg:
            assert bool(jpeg.getexif()) == im["exif"]


def test_a_fraction_of_the_images_carry_a_phone_gps_fix_as_recorded(tmp_path):
    from PIL import Image

    from satsfm.geo.enu import LocalEnu
    from satsfm.gps.exif import read_gps

    conf = SynthConfig(n_images=30, half_extent_m=60.0, cameras=1, width=64, height=48, gps_fraction=0.5,
                       gps_sigma_m=8.0, gps_outlier_rate=0.2)  # fmt: skip
    site = synthesize_site(conf, tmp_path / "site")
    record, _ = load_site_record(site)
    with_fix = 0
    for stem, im in record["images"].items():
        ref = json.loads((site / "reference" / f"{stem}.json").read_text())["extrinsics"]
        with Image.open(site / "ground" / f"{stem}.jpg") as jpeg:
            fix, _ = read_gps(jpeg)
        assert (fix is None) == (im["gps_offset_grid_m"] is None)
        if fix is None:
            continue
        with_fix += 1
        east, north, _ = LocalEnu(ref["lat"], ref["lon"]).enu_from_lla(fix.lat_deg, fix.lon_deg, 0.0)
        # the grid is turned from true north by the meridian convergence (about 1.5 deg here)
        assert np.hypot(east, north) == pytest.approx(np.hypot(*im["gps_offset_grid_m"]), abs=0.05)
        assert fix.dop == 8.0 and (np.hypot(east, north) >= 50.0) == im["gps_outlier"]
    assert 9 <= with_fix <= 21
    plain = synthesize_site(SynthConfig(n_images=4, half_extent_m=60.0, cameras=1, width=64, height=48),
                            tmp_path / "plain")  # fmt: skip
    for path in (plain / "ground").glob("*.jpg"):
        with Image.open(path) as jpeg:
            assert read_gps(jpeg)[0] is None


def test_held_out_seeds_are_refused_but_for_the_held_out_benchmark(tmp_path):
    from satsfm.synthetic.config import HELDOUT_SEEDS

    conf = SynthConfig(n_images=2, half_extent_m=60.0, cameras=1, width=64, height=48, seed=HELDOUT_SEEDS[0])
    with pytest.raises(SatsfmError, match="is a held-out seed"):
        synthesize_site(conf, tmp_path / "site")
    assert synthesize_site(conf, tmp_path / "site", heldout=True).is_dir()


def test_camera_lat_lon_lands_on_its_ortho_pixel(campus_site):
    """The reference lat/lon of every camera maps to the ortho pixel under its local position (< 1 px)."""
    site = load_site(campus_site)
    record, conf = load_site_record(campus_site)
    raster = GeoRaster(site.raster_paths[0])
    he, gsd = conf.half_extent_m, conf.gsd_m
    worst = 0.0
    for stem, path in site.reference_paths.items():
        ext = read_metadata(path).extrinsics
        col, row = raster.pixel_from_lat_lon(ext.lat_deg, ext.lon_deg)
        x, y, z = record["images"][stem]["center_grid_m"]
        worst = max(worst, abs(col - (x + he) / gsd), abs(row - (he - y) / gsd))
        assert ext.alt_m == pytest.approx(conf.ground_alt_m + z)
        heading, pitch, roll = heading_pitch_roll_from_cam_from_enu(ext.cam_from_enu())
        assert heading == pytest.approx(record["images"][stem]["heading_true_deg"], abs=1e-6)
        assert pitch == pytest.approx(record["images"][stem]["pitch_deg"], abs=1e-6)
    assert worst < 1e-3  # pixels


def test_same_seed_same_bytes_other_seed_other_site(tmp_path, campus_site):
    conf = SynthConfig(scenario="campus", n_images=10, half_extent_m=60.0, seed=3)
    again = synthesize_site(conf, tmp_path / "again")
    for a in sorted((campus_site / "ground").iterdir()):
        assert (again / "ground" / a.name).read_bytes() == a.read_bytes()
    tif = next((campus_site / "maxar").iterdir()).name
    assert (again / "maxar" / tif).read_bytes() == (campus_site / "maxar" / tif).read_bytes()
    other = synthesize_site(SynthConfig(scenario="campus", n_images=2, half_extent_m=60.0, seed=4), tmp_path / "other")
    first = sorted((campus_site / "ground").iterdir())[0].name
    assert (other / "ground" / first).read_bytes() != (campus_site / "ground" / first).read_bytes()
    rec_a, rec_b = (json.loads((p / "site.json").read_text()) for p in (campus_site, other))
    assert rec_a["images"][first[:-4]]["center_grid_m"] != rec_b["images"][first[:-4]]["center_grid_m"]


def test_degraded_steps_are_nested(tmp_path):
    kinds = {}
    for step in (2, 4):
        conf = SynthConfig(
            scenario="degraded", degraded_step=step, n_images=20, half_extent_m=60.0, cameras=1, width=64, height=48
        )
        record, _ = load_site_record(synthesize_site(conf, tmp_path / f"s{step}"))
        kinds[step] = {s: im["degradation"] for s, im in record["images"].items()}
    low = {s for s, k in kinds[2].items() if k}
    high = {s for s, k in kinds[4].items() if k}
    assert low <= high and len(high) > len(low) > 0
    assert all(kinds[4][s] == kinds[2][s] for s in low)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"scenario": "castle"}, "unknown scenario 'castle'"),
        ({"width": 0}, "image size 0x480 px"),
        ({"n_images": 1}, "at least 2 images"),
        ({"hfov_deg": 200.0}, "hfov 200.0 deg"),
        ({"gsd_m": -1.0}, "ortho GSD"),
        ({"cameras": 0}, "cameras must be 1..8"),
        ({"exif_strip_fraction": 1.5}, "EXIF strip fraction"),
        ({"gps_fraction": -0.1}, "GPS fraction"),
        ({"gps_sigma_m": 0.0}, "GPS sigma"),
        ({"camera_height_m": 0.2}, "camera heights"),
        ({"scenario": "two-zones", "half_extent_m": 60.0}, "needs a half extent of at least 134 m"),
    ],
)
def test_nonsense_configs_are_refused(tmp_path, changes, message):
    with pytest.raises(SatsfmError, match=message):
        synthesize_site(SynthConfig(**changes), tmp_path / "site")
    assert not (tmp_path / "site").exists()


def test_output_folder_checks(tmp_path, campus_site):
    with pytest.raises(SatsfmError, match="is not empty"):
        synthesize_site(SynthConfig(n_images=2, half_extent_m=60.0), campus_site)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(SatsfmError, match="exists and is not a folder"):
        synthesize_site(SynthConfig(n_images=2, half_extent_m=60.0), blocker)
    with pytest.raises(SatsfmError, match="cannot write to output folder"):
        synthesize_site(SynthConfig(n_images=2, half_extent_m=60.0), blocker / "site")
    small = {"half_extent_m": 60.0, "cameras": 1, "width": 64, "height": 48}
    out = synthesize_site(SynthConfig(n_images=2, **small), tmp_path / "o")
    synthesize_site(SynthConfig(n_images=3, **small), out, overwrite=True)
    assert len(list((out / "ground").iterdir())) == 3 and len(list((out / "reference").iterdir())) == 3
