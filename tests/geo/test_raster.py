import numpy as np
import pyproj
import pytest

from satsfm.errors import SatsfmError
from satsfm.geo.enu import LocalEnu
from satsfm.geo.raster import GeoRaster, PixelWindow


def _utm_raster(geotiff_factory, bands=3, dtype=np.uint8, **kwargs):
    rng = np.random.default_rng(0)
    data = rng.integers(0, 200, size=(bands, 200, 300)).astype(dtype)
    # Top-left corner near (39.16 N, -76.89 E), UTM zone 18N, 0.5 m pixels.
    return geotiff_factory(data, crs="EPSG:32618", origin_xy=(336000.0, 4336000.0), pixel_size=0.5, **kwargs), data


class TestGeometry:
    def test_utm_pixel_lat_lon_round_trip_and_gsd(self, geotiff_factory):
        path, _ = _utm_raster(geotiff_factory)
        raster = GeoRaster(path)
        assert (raster.width, raster.height, raster.band_count) == (300, 200, 3)
        assert raster.crs.to_epsg() == 32618
        col = np.array([0.0, 0.5, 150.25, 299.5])
        row = np.array([0.0, 0.5, 100.75, 199.5])
        lat, lon = raster.lat_lon_from_pixel(col, row)
        col2, row2 = raster.pixel_from_lat_lon(lat, lon)
        np.testing.assert_allclose(col2, col, atol=1e-6)
        np.testing.assert_allclose(row2, row, atol=1e-6)
        # UTM metres are nearly ground metres (scale factor ~0.9997 here).
        assert raster.gsd_m == pytest.approx((0.5, 0.5), rel=1e-3)
        # The corner is exactly the geotransform's origin.
        x, y = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32618", always_xy=True).transform(lon[0], lat[0])
        assert (x, y) == pytest.approx((336000.0, 4336000.0), abs=1e-6)

    def test_pixel_enu_round_trip(self, geotiff_factory):
        path, _ = _utm_raster(geotiff_factory)
        raster = GeoRaster(path)
        lat0, lon0 = raster.center_lat_lon
        frame = LocalEnu(lat0, lon0)
        enu = raster.enu_from_pixel(frame, [150.0, 160.0, 150.0], [100.0, 100.0, 90.0])
        assert enu[0] == pytest.approx([0.0, 0.0], abs=1e-6)
        # 10 px right is ~5 m east; 10 px up is ~5 m north (grid north, off by the convergence).
        assert np.linalg.norm(enu[1] - enu[0]) == pytest.approx(5.0, rel=1e-3)
        assert enu[1][0] > 4.99 and enu[2][1] > 4.99
        col, row = raster.pixel_from_enu(frame, enu)
        np.testing.assert_allclose(col, [150.0, 160.0, 150.0], atol=1e-6)
        np.testing.assert_allclose(row, [100.0, 100.0, 90.0], atol=1e-6)

    def test_web_mercator_reports_true_ground_distance(self, geotiff_factory):
        x, y = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True).transform(-122.0, 37.0)
        data = np.zeros((3, 64, 64), np.uint8)
        raster = GeoRaster(geotiff_factory(data, crs="EPSG:3857", origin_xy=(x - 19.1, y + 19.1), pixel_size=0.597))
        gx, gy = raster.gsd_m
        assert gx == pytest.approx(0.597 * np.cos(np.radians(37.0)), rel=2e-3)
        # Web Mercator is conformal on the sphere, not on WGS84: rows and columns differ by ~0.4% here.
        assert gy == pytest.approx(gx, rel=1e-2)
        assert 0.47 < gx < 0.49

    def test_swiss_national_grid(self, geotiff_factory):
        data = np.zeros((1, 50, 50), np.uint16)
        raster = GeoRaster(geotiff_factory(data, crs="EPSG:2056", origin_xy=(2600000.0, 1200000.0), pixel_size=0.25))
        lat, lon = raster.lat_lon_from_pixel(0.0, 0.0)
        assert (float(lat), float(lon)) == pytest.approx((46.951, 7.4386), abs=1e-3)  # Bern, LV95's origin
        assert raster.gsd_m == pytest.approx((0.25, 0.25), rel=1e-3)
        assert raster.crs_name == "EPSG:2056"

    def test_contains_pixel(self, geotiff_factory):
        raster = GeoRaster(_utm_raster(geotiff_factory)[0])
        np.testing.assert_array_equal(
            raster.contains_pixel([-0.1, 0.0, 299.9, 300.0], [5.0, 5.0, 5.0, 5.0]), [False, True, True, False]
        )


class TestPixels:
    def test_window_read_is_boundless(self, geotiff_factory):
        path, data = _utm_raster(geotiff_factory)
        raster = GeoRaster(path)
        window = raster.read(PixelWindow(290, 190, 20, 20))
        assert window.shape == (20, 20, 3) and window.dtype == np.uint8
        np.testing.assert_array_equal(window[:10, :10], np.moveaxis(data[:, 190:, 290:], 0, -1))
        assert not window[10:, :].any() and not window[:, 10:].any()
        np.testing.assert_array_equal(raster.read_rgb(PixelWindow(0, 0, 5, 5)), np.moveaxis(data[:, :5, :5], 0, -1))

    def test_gray_uint16_is_stretched_over_the_whole_raster(self, geotiff_factory):
        ramp = np.tile(np.arange(1000, 1000 + 2000, 10, dtype=np.uint16), (50, 1))[None]  # 1 x 50 x 200
        raster = GeoRaster(geotiff_factory(ramp, crs="EPSG:32618", origin_xy=(3e5, 4e6), pixel_size=0.5))
        rgb = raster.read_rgb()
        assert rgb.shape == (50, 200, 3) and rgb.dtype == np.uint8
        assert (rgb[..., 0] == rgb[..., 2]).all()
        assert rgb[0, 0, 0] == 0 and rgb[0, -1, 0] == 255 and 120 < rgb[0, 100, 0] < 135
        # A window gets the same mapping as the whole raster.
        np.testing.assert_array_equal(raster.read_rgb(PixelWindow(100, 0, 10, 5)), rgb[:5, 100:110])

    def test_four_band_rgba_and_bgr_colorinterp(self, geotiff_factory):
        data = np.stack([np.full((8, 8), v, np.uint8) for v in (10, 20, 30, 255)])
        rgba = GeoRaster(
            geotiff_factory(
                data,
                crs="EPSG:32618",
                origin_xy=(3e5, 4e6),
                pixel_size=0.5,
                colorinterp=("red", "green", "blue", "alpha"),
            )
        )
        assert rgba.read_rgb()[0, 0].tolist() == [10, 20, 30]
        bgrn = GeoRaster(
            geotiff_factory(
                data,
                crs="EPSG:32618",
                origin_xy=(3e5, 4e6),
                pixel_size=0.5,
                colorinterp=("blue", "green", "red", "undefined"),
            )
        )
        assert bgrn.read_rgb()[0, 0].tolist() == [30, 20, 10]

    def test_float_raster(self, geotiff_factory):
        data = np.linspace(0.0, 1.0, 3 * 20 * 20, dtype=np.float32).reshape(3, 20, 20)
        rgb = GeoRaster(geotiff_factory(data, crs="EPSG:32618", origin_xy=(3e5, 4e6), pixel_size=0.5)).read_rgb()
        assert rgb.dtype == np.uint8 and rgb.min() == 0 and rgb.max() == 255


class TestBadInput:
    def test_no_crs(self, geotiff_factory):
        path = geotiff_factory(np.zeros((1, 4, 4), np.uint8), crs=None, origin_xy=(0, 0), pixel_size=1.0)
        with pytest.raises(SatsfmError, match="has no CRS"):
            GeoRaster(path)

    def test_missing_and_not_a_raster(self, tmp_path):
        with pytest.raises(SatsfmError, match="not found"):
            GeoRaster(tmp_path / "nope.tif")
        bad = tmp_path / "bad.tif"
        bad.write_text("not a tiff")
        with pytest.raises(SatsfmError, match="cannot read raster"):
            GeoRaster(bad)
