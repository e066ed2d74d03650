import numpy as np
import pyproj
import pytest

from satsfm.crossview.tiling import site_frame, tile_raster
from satsfm.errors import SatsfmError
from satsfm.geo.raster import GeoRaster, PixelWindow


def test_utm_cells_are_70_m_with_half_overlap_and_cover_the_raster(geotiff_factory):
    data = np.zeros((1, 210, 280), np.uint8)  # 140 m x 105 m at 0.5 m
    raster = GeoRaster(geotiff_factory(data, crs="EPSG:32618", origin_xy=(336000.0, 4336000.0), pixel_size=0.5))
    frame = site_frame([raster])
    cells = tile_raster(raster, 0, frame)
    assert [c.id.split("/")[1] for c in cells] == ["0_0", "0_1", "0_2", "1_0", "1_1", "1_2"]
    assert {(c.window.col_off, c.window.row_off) for c in cells} == {(0, 0), (70, 0), (140, 0), (0, 70), (70, 70),
                                                                     (140, 70)}  # fmt: skip
    assert all(c.window.width == c.window.height == 140 for c in cells)
    for c in cells:
        tl, tr, br, bl = c.footprint_enu_m
        assert np.linalg.norm(tr - tl) == pytest.approx(70.0, abs=0.05)
        assert np.linalg.norm(bl - tl) == pytest.approx(70.0, abs=0.05)
    # the site frame sits at the raster centre; in it the UTM grid is turned by the meridian convergence
    # (-1.2 deg here), so the 140 m x 105 m raster spans 70 cos(g) + 52.5 |sin(g)| = 71.1 m east of the centre
    corners = np.concatenate([c.footprint_enu_m for c in cells])
    assert corners[:, 0].max() == pytest.approx(71.1, abs=0.1) and corners[:, 0].min() == pytest.approx(-71.1, abs=0.1)
    assert corners[:, 1].max() == pytest.approx(53.9, abs=0.1)


def test_web_mercator_cells_are_sized_in_ground_metres(geotiff_factory):
    x, y = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True).transform(-122.0, 37.0)
    data = np.zeros((3, 300, 300), np.uint8)
    raster = GeoRaster(geotiff_factory(data, crs="EPSG:3857", origin_xy=(x, y), pixel_size=0.597))
    cells = tile_raster(raster, 0, site_frame([raster]))
    assert cells[0].window.width == round(70.0 / raster.gsd_m[0]) == 147  # not 117 px of 0.597 CRS units
    tl, tr, _, bl = cells[0].footprint_enu_m
    assert np.linalg.norm(tr - tl) == pytest.approx(70.0, rel=5e-3)
    assert len(cells) == 16  # 300 px: starts 0, 51, 102, 153 on both axes (stride <= 74 px)
    assert sorted({c.window.col_off for c in cells}) == [0, 51, 102, 153]


def test_search_window_limits_the_cells(geotiff_factory):
    data = np.zeros((1, 400, 400), np.uint8)
    raster = GeoRaster(geotiff_factory(data, crs="EPSG:32618", origin_xy=(336000.0, 4336000.0), pixel_size=0.5))
    cells = tile_raster(raster, 0, site_frame([raster]), search=PixelWindow(100, 100, 140, 140))
    assert len(cells) == 1 and cells[0].window == PixelWindow(100, 100, 140, 140)
    with pytest.raises(SatsfmError, match="outside raster"):
        tile_raster(raster, 0, site_frame([raster]), search=PixelWindow(500, 500, 10, 10))
    with pytest.raises(SatsfmError, match="overlap"):
        tile_raster(raster, 0, site_frame([raster]), overlap=1.0)
