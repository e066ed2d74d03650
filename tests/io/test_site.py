import numpy as np
import pytest

from satsfm.errors import SatsfmError
from satsfm.io.site import load_site, summarize_site
from tests.conftest import write_site

META = {"extrinsics": {"lat": 39.1623696, "lon": -76.8923970}}


class TestLoadSite:
    def test_cvgl_layout(self, tmp_path):
        root = write_site(tmp_path / "WRIVA-CVGL-DEV-001", {"b": META, "a": META, "c": None}, image_suffix=".jpg")
        (root / "maxar").mkdir()
        (root / "maxar" / "2025-01-23-x.tif").write_bytes(b"")
        (root / "ground" / "notes.txt").write_text("ignored")
        site = load_site(root)
        assert site.name == "WRIVA-CVGL-DEV-001"
        assert site.stems == ("a", "b", "c")
        assert [p.name for p in site.raster_paths] == ["2025-01-23-x.tif"]
        assert sorted(site.reference_paths) == ["a", "b"]
        assert site.image_path("b").name == "b.jpg"

    def test_alternate_layout_with_metadata_beside_images(self, tmp_path):
        root = write_site(tmp_path / "s", {"x": META, "y": META}, image_dir="image", reference_beside_image=True)
        (root / "maxar-optical").mkdir()
        (root / "maxar-optical" / "sat.TIFF").write_bytes(b"")
        site = load_site(root, require_rasters=True)
        assert site.stems == ("x", "y")
        assert site.reference_paths["x"] == root / "image" / "x.json"
        assert len(site.raster_paths) == 1

    def test_bad_sites(self, tmp_path):
        with pytest.raises(SatsfmError, match="site folder not found"):
            load_site(tmp_path / "missing")
        (tmp_path / "empty").mkdir()
        with pytest.raises(SatsfmError, match="no image folder"):
            load_site(tmp_path / "empty")
        (tmp_path / "empty" / "ground").mkdir()
        with pytest.raises(SatsfmError, match="no images"):
            load_site(tmp_path / "empty")
        root = write_site(tmp_path / "norasters", {"a": META})
        with pytest.raises(SatsfmError, match="no satellite raster"):
            load_site(root, require_rasters=True)
        root = write_site(tmp_path / "dup", {"a": META})
        write_site(root, {"a": META}, image_suffix=".jpg")
        with pytest.raises(SatsfmError, match="share the stem 'a'"):
            load_site(root)


def test_summarize_counts_cameras_inside_each_raster(tmp_path, geotiff_factory):
    inside = {"extrinsics": {"lat": 39.15733, "lon": -76.89722}}  # inside the 150 m x 100 m raster below
    outside = {"extrinsics": {"lat": 39.20, "lon": -76.89722}}
    root = write_site(tmp_path / "s", {"a": inside, "b": outside, "c": {"fname": "c.png"}})
    tif = geotiff_factory(
        np.zeros((3, 200, 300), np.uint8), crs="EPSG:32618", origin_xy=(336000.0, 4336000.0), pixel_size=0.5
    )
    (root / "maxar").mkdir()
    tif.rename(root / "maxar" / "sat.tif")
    summary = summarize_site(load_site(root))
    assert (summary.n_images, summary.n_references) == (3, 2)
    (raster,) = summary.rasters
    assert raster.crs == "EPSG:32618" and raster.n_references_inside == 1
