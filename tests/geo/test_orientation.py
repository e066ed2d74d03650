import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from satsfm.geo.angles import wrap_deg
from satsfm.geo.orientation import (
    cam_from_enu_from_heading_pitch_roll,
    cam_from_enu_from_opk,
    enu_from_photo_from_opk,
    heading_pitch_roll_from_cam_from_enu,
    opk_from_cam_from_enu,
    pitch_roll_from_up,
)


def _is_rotation(R: np.ndarray) -> bool:
    return np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)


class TestOpk:
    def test_matrix_equals_scipy_zyx_euler(self):
        """WRIVA's M = Rx(omega) Ry(phi) Rz(kappa) equals scipy's intrinsic-free 'zyx' [kappa, phi, omega]."""
        for omega, phi, kappa in [(88.0, -35.0, 1.5), (10.0, 20.0, -30.0), (-120.0, 5.0, 170.0)]:
            M = enu_from_photo_from_opk(omega, phi, kappa)
            expected = Rotation.from_euler("zyx", [kappa, phi, omega], degrees=True).as_matrix()
            np.testing.assert_allclose(M, expected, atol=1e-12)

    @pytest.mark.parametrize("azimuth", np.arange(-180.0, 180.0, 15.0))
    def test_level_camera_facing_azimuth(self, azimuth):
        R = cam_from_enu_from_heading_pitch_roll(azimuth, 0.0, 0.0)
        assert _is_rotation(R)
        np.testing.assert_allclose(cam_from_enu_from_opk(90.0, -azimuth, 0.0), R, atol=1e-12)
        if abs(azimuth) < 90.0:  # phi = -A is inside asin's range: the decomposition returns it
            np.testing.assert_allclose(opk_from_cam_from_enu(R), [90.0, -azimuth, 0.0], atol=1e-9)

    def test_round_trip_random_rotations(self):
        rng = np.random.default_rng(1)
        for R in Rotation.random(200, random_state=rng).as_matrix():
            R2 = cam_from_enu_from_opk(*opk_from_cam_from_enu(R))
            assert np.abs(R2 - R).max() < 1e-9

    def test_round_trip_at_gimbal_lock(self):
        for azimuth in (90.0, -90.0):
            R = cam_from_enu_from_heading_pitch_roll(azimuth, 0.0, 7.0)
            assert np.abs(cam_from_enu_from_opk(*opk_from_cam_from_enu(R)) - R).max() < 1e-9

    def test_known_orientations(self):
        # (0, 0, 0): nadir, image up = north.
        assert heading_pitch_roll_from_cam_from_enu(cam_from_enu_from_opk(0.0, 0.0, 0.0)) == pytest.approx(
            (0.0, -90.0, 0.0), abs=1e-9
        )
        # (90, 0, 0): level, facing north; with kappa = 0, pitch = omega - 90.
        for omega in (60.0, 90.0, 100.0):
            h, p, r = heading_pitch_roll_from_cam_from_enu(cam_from_enu_from_opk(omega, 0.0, 0.0))
            assert (h, p, r) == pytest.approx((0.0, omega - 90.0, 0.0), abs=1e-9)


class TestHeadingPitchRoll:
    def test_axes_of_a_known_camera(self):
        R = cam_from_enu_from_heading_pitch_roll(90.0, 0.0, 0.0)  # facing east
        np.testing.assert_allclose(R[2], [1, 0, 0], atol=1e-12)  # optical axis east
        np.testing.assert_allclose(R[0], [0, -1, 0], atol=1e-12)  # image right = south
        np.testing.assert_allclose(R[1], [0, 0, -1], atol=1e-12)  # image down = down
        R = cam_from_enu_from_heading_pitch_roll(0.0, 0.0, 10.0)  # positive roll: the right side goes down
        assert R[0][2] < 0

    def test_round_trip_and_optical_axis(self):
        rng = np.random.default_rng(2)
        for h, p, r in zip(
            rng.uniform(-180, 180, 100), rng.uniform(-85, 85, 100), rng.uniform(-60, 60, 100), strict=True
        ):
            R = cam_from_enu_from_heading_pitch_roll(h, p, r)
            assert _is_rotation(R)
            h2, p2, r2 = heading_pitch_roll_from_cam_from_enu(R)
            assert (wrap_deg(h2 - h), p2 - p, r2 - r) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
            axis = R[2]  # optical axis in ENU
            assert np.degrees(np.arctan2(axis[0], axis[1])) == pytest.approx(h2, abs=1e-9)
            assert np.degrees(np.arcsin(axis[2])) == pytest.approx(p2, abs=1e-9)

    def test_straight_down_takes_heading_from_image_up(self):
        R = cam_from_enu_from_heading_pitch_roll(40.0, -90.0, 0.0)
        assert heading_pitch_roll_from_cam_from_enu(R) == pytest.approx((40.0, -90.0, 0.0), abs=1e-9)
        R = cam_from_enu_from_heading_pitch_roll(-150.0, 90.0, 0.0)
        assert heading_pitch_roll_from_cam_from_enu(R) == pytest.approx((-150.0, 90.0, 0.0), abs=1e-9)


@pytest.mark.parametrize(("heading_deg", "pitch_deg", "roll_deg"), [(0, -6, 0), (137, 12, -4), (-95, -25, 9)])
def test_pitch_and_roll_come_back_from_the_up_direction(heading_deg, pitch_deg, roll_deg):
    up_cam = cam_from_enu_from_heading_pitch_roll(heading_deg, pitch_deg, roll_deg) @ [0.0, 0.0, 1.0]
    assert pitch_roll_from_up(up_cam) == pytest.approx((pitch_deg, roll_deg), abs=1e-9)
