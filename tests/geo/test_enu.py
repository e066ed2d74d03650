import numpy as np
import pyproj
import pytest

from satsfm.geo.enu import LocalEnu


class TestLocalEnu:
    def test_round_trip_within_a_micrometre(self):
        rng = np.random.default_rng(0)
        frame = LocalEnu(39.1623696, -76.8923970, 52.3)
        lat = frame.origin_lat_deg + rng.uniform(-0.02, 0.02, 500)
        lon = frame.origin_lon_deg + rng.uniform(-0.02, 0.02, 500)
        alt = rng.uniform(-50, 300, 500)
        enu = frame.enu_from_lla(lat, lon, alt)
        lat2, lon2, alt2 = frame.lla_from_enu(enu)
        # Compare the round trip in ECEF metres, so the tolerance is a distance.
        ecef = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978")
        xyz1 = np.stack(ecef.transform(lat, lon, alt), -1)
        xyz2 = np.stack(ecef.transform(lat2, lon2, alt2), -1)
        assert np.linalg.norm(xyz1 - xyz2, axis=-1).max() < 1e-6
        # And back from ENU too.
        assert np.abs(frame.enu_from_lla(lat2, lon2, alt2) - enu).max() < 1e-6

    def test_axes_point_east_north_up(self):
        frame = LocalEnu(55.7, 13.19, 0.0)
        geod = pyproj.Geod(ellps="WGS84")
        lon_e, lat_e, _ = geod.fwd(13.19, 55.7, 90.0, 100.0)
        lon_n, lat_n, _ = geod.fwd(13.19, 55.7, 0.0, 100.0)
        east = frame.enu_from_lla(lat_e, lon_e, 0.0)
        north = frame.enu_from_lla(lat_n, lon_n, 0.0)
        assert east[0] == pytest.approx(100.0, abs=1e-3) and abs(east[1]) < 1e-3
        assert north[1] == pytest.approx(100.0, abs=1e-3) and abs(north[0]) < 1e-3
        # The ellipsoid curves away below the tangent plane: 100 m off, about 0.8 mm down.
        assert -1e-3 < north[2] < -0.5e-3
        assert frame.enu_from_lla(55.7, 13.19, 10.0) == pytest.approx([0.0, 0.0, 10.0], abs=1e-9)

    def test_shapes_and_two_column_input(self):
        frame = LocalEnu(10.0, 20.0)
        assert frame.enu_from_lla(np.full((4, 5), 10.0), 20.0).shape == (4, 5, 3)
        lat, lon, alt = frame.lla_from_enu(np.array([[10.0, 20.0], [0.0, 0.0]]))
        # up = 0 is the tangent plane, which lies above the ellipsoid away from the origin (22 m: 39 um).
        assert lat.shape == (2,) and alt == pytest.approx([3.94e-5, 0.0], abs=1e-6)
        with pytest.raises(ValueError, match="shape"):
            frame.lla_from_enu(np.zeros((3, 4)))

    def test_from_mean_across_antimeridian(self):
        frame = LocalEnu.from_mean([1.0, 3.0], [179.0, -179.0], [10.0, 20.0])
        assert frame.origin_lat_deg == pytest.approx(2.0)
        assert abs(abs(frame.origin_lon_deg) - 180.0) < 1e-9
        assert frame.origin_alt_m == pytest.approx(15.0)

    def test_dict_round_trip_and_bad_origin(self):
        frame = LocalEnu(1.5, 2.5, 3.5)
        assert LocalEnu.from_dict(frame.to_dict()) == frame
        with pytest.raises(ValueError):
            LocalEnu(91.0, 0.0)
