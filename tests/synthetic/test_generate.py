import json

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
    assert meta.intrinsics.width == 640 and meta.intrinsics.cx == 319.5
    assert meta.extra["calibration"] == "synthetic" and meta.fname == site.image_paths[0].name
    raster = GeoRaster(site.raster_paths[0])
    assert (raster.width, raster.height) == (240, 240) and raster.gsd_m == pytest.approx((0.5, 0.5), rel=1e-3)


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
            scenario="degraded", degraded_step=step, n_images=20, half_extent_m=60.0, width=64, height=48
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
    out = synthesize_site(SynthConfig(n_images=2, half_extent_m=60.0, width=64, height=48), tmp_path / "o")
    synthesize_site(SynthConfig(n_images=3, half_extent_m=60.0, width=64, height=48), out, overwrite=True)
    assert len(list((out / "ground").iterdir())) == 3 and len(list((out / "reference").iterdir())) == 3
