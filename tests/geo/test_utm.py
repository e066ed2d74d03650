import numpy as np
import pyproj
import pytest

from satsfm.geo.angles import angle_diff_deg, wrap_deg
from satsfm.geo.utm import (
    grid_from_true_heading_deg,
    meridian_convergence_deg,
    true_from_grid_heading_deg,
    utm_crs_for,
    utm_zone,
)


def test_wrap_and_diff():
    assert wrap_deg(180.0) == -180.0
    assert wrap_deg(-180.0) == -180.0
    assert wrap_deg(190.0) == pytest.approx(-170.0)
    np.testing.assert_allclose(wrap_deg([359.0, -361.0, 0.0]), [-1.0, -1.0, 0.0])
    assert angle_diff_deg(-179.0, 179.0) == pytest.approx(2.0)
    assert angle_diff_deg(179.0, -179.0) == pytest.approx(-2.0)


@pytest.mark.parametrize(
    ("lat", "lon", "epsg"),
    [
        (39.16, -76.89, 32618),
        (-33.9, 18.4, 32734),
        (55.7, 13.19, 32633),
        (60.0, 5.0, 32632),  # Norway's widened zone 32V
        (78.0, 15.0, 32633),  # Svalbard
        (0.0, 179.9, 32660),
    ],
)
def test_utm_zone_choice(lat, lon, epsg):
    assert utm_crs_for(lat, lon).to_epsg() == epsg


def test_utm_zone_rejects_polar():
    with pytest.raises(ValueError):
        utm_zone(85.0, 0.0)


class TestMeridianConvergence:
    def test_matches_pyproj_factors_and_the_textbook_approximation(self):
        crs = utm_crs_for(39.16, -76.89)
        gamma = meridian_convergence_deg(crs, 39.16, -76.89)
        assert gamma == pytest.approx(pyproj.Proj(crs).get_factors(-76.89, 39.16).meridian_convergence, abs=1e-12)
        assert gamma == pytest.approx((-76.89 + 75.0) * np.sin(np.radians(39.16)), abs=0.01)
        assert gamma == pytest.approx(-1.19, abs=0.01)
        assert meridian_convergence_deg(crs, 39.16, -75.0) == pytest.approx(0.0, abs=1e-9)

    @pytest.mark.parametrize(("lat", "lon"), [(39.16, -76.89), (47.0, 9.0), (-33.9, 18.4)])
    def test_grid_heading_of_true_north_and_east(self, lat, lon):
        """Project real displacements: their grid azimuths, corrected, must be the true azimuths."""
        crs = utm_crs_for(lat, lon)
        to_grid = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
        geod = pyproj.Geod(ellps="WGS84")
        gamma = meridian_convergence_deg(crs, lat, lon)
        x0, y0 = to_grid.transform(lon, lat)
        for true_azimuth in (0.0, 90.0, -135.0):
            lon1, lat1, _ = geod.fwd(lon, lat, true_azimuth, 50.0)
            x1, y1 = to_grid.transform(lon1, lat1)
            grid_azimuth = np.degrees(np.arctan2(x1 - x0, y1 - y0))
            assert true_from_grid_heading_deg(grid_azimuth, gamma) == pytest.approx(wrap_deg(true_azimuth), abs=1e-4)
            assert grid_from_true_heading_deg(true_azimuth, gamma) == pytest.approx(grid_azimuth, abs=1e-4)

    def test_rejects_geographic_crs(self):
        with pytest.raises(ValueError, match="projected"):
            meridian_convergence_deg(pyproj.CRS("EPSG:4326"), 0.0, 0.0)
