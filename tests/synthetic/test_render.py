import numpy as np
import pytest

from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll
from satsfm.synthetic.generate import GROUND_SUN
from satsfm.synthetic.render import INSTANCE_GROUND, INSTANCE_SKY, Camera, Renderer, instance_id
from satsfm.synthetic.scene import Building, Layout, Scene, road_grid


@pytest.fixture(scope="module")
def renderer():
    box = Building(0, cx=0.0, cy=10.0, half_w=4.0, half_d=2.0, height=6.0, yaw_deg=0.0, style=1)
    layout = Layout(30.0, (box,), (), roads=road_grid(30.0))
    return Renderer(Scene(layout, seed=0, sun=GROUND_SUN), GROUND_SUN)


CAM = Camera.from_hfov(160, 120, 70.0)


def test_intrinsics_convention():
    assert CAM.cx == 79.5 and CAM.cy == 59.5  # pixel centres at integers
    assert CAM.fx == pytest.approx(80.0 / np.tan(np.radians(35.0)))


def test_ground_depth_matches_geometry(renderer):
    # Looking south (away from the box), 20 deg down from 1.6 m: the optical axis meets the ground
    # at range 1.6 / sin(20 deg), which is the z-depth at the principal point.
    R = cam_from_enu_from_heading_pitch_roll(180.0, -20.0, 0.0)
    result = renderer.render(CAM, R, np.array([0.0, 0.0, 1.6]))
    assert result.instance[60, 80] == INSTANCE_GROUND
    depth = 0.5 * (result.depth[59, 79] + result.depth[60, 80])  # the two pixels around the centre
    assert depth == pytest.approx(1.6 / np.sin(np.radians(20.0)), rel=5e-3)
    assert result.instance[0, 80] == INSTANCE_SKY and np.isinf(result.depth[0, 80])
    assert result.rgb.shape == (120, 160, 3) and result.rgb.dtype == np.uint8


def test_box_face_and_depth(renderer):
    # Facing north towards the box: its -y' face (face 3) is 8 m ahead.
    R = cam_from_enu_from_heading_pitch_roll(0.0, 0.0, 0.0)
    result = renderer.render(CAM, R, np.array([0.0, 0.0, 1.6]))
    assert result.instance[60, 80] == instance_id(0, 3)
    assert result.depth[60, 80] == pytest.approx(8.0, abs=1e-4)
    assert result.visible_buildings == [0]
    # The face's width: 8 m at 8 m range spans 2 * atan(0.5) = 53 deg of the 70 deg field of view.
    cols = np.flatnonzero(result.instance[60] == instance_id(0, 3))
    assert (cols.max() - cols.min() + 1) == pytest.approx(CAM.fx * 2 * 4.0 / 8.0, abs=2)
    # From the east, looking west: the +x' face (face 0).
    R = cam_from_enu_from_heading_pitch_roll(-90.0, 0.0, 0.0)
    result = renderer.render(CAM, R, np.array([10.0, 10.0, 1.6]))
    assert result.instance[60, 80] == instance_id(0, 0)
    assert result.depth[60, 80] == pytest.approx(6.0, abs=1e-4)


def test_render_is_deterministic(renderer):
    R = cam_from_enu_from_heading_pitch_roll(20.0, -5.0, 1.0)
    a = renderer.render(CAM, R, np.array([1.0, 0.0, 1.6])).rgb
    b = renderer.render(CAM, R, np.array([1.0, 0.0, 1.6])).rgb
    np.testing.assert_array_equal(a, b)
