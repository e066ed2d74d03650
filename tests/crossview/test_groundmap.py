"""The ground map learns which satellite colours are open ground and which are buildings from where a
placed view sees each."""

import numpy as np

from satsfm.crossview.bev import BevGrid
from satsfm.crossview.groundmap import GroundColours, lab_of

LAWN, ROOF, POND = (70, 150, 60), (200, 90, 90), (40, 60, 200)


def test_colours_under_a_placed_view_give_ground_and_building_probabilities():
    # 100 m x 100 m at 0.5 m, east to the right, north up; a roof 6-9 m north of the camera at the centre
    rgb = np.full((200, 200, 3), LAWN, np.uint8)
    rgb[82:88, 90:110] = ROOF  # rows 82-87: 6-9 m north
    rgb[:10, :10] = POND  # never under the view
    px_from_enu = np.array([[2.0, 0.0, 99.5], [0.0, -2.0, 99.5]])
    grid = BevGrid(half_width_m=4.0, near_m=0.0, far_m=9.0, resolution_m=0.5)
    forward_m = grid.cell_xy()[..., 1]
    ground, building = forward_m < 6.0, forward_m >= 6.0  # the view sees lawn up to a facade 6 m ahead
    colours = GroundColours()
    lab = lab_of(rgb)
    colours.add_view(lab, px_from_enu, 0.0, 0.0, 0.0, grid, ground, building | ground)
    assert colours.images == 1
    assert colours.ground.sum() == ground.sum() and colours.building.sum() == building.sum()
    p = colours.probability(lab)
    assert p[150, 150] > 0.99  # lawn
    assert p[85, 100] < 0.01  # the middle of the roof
    assert p[5, 5] == 0.5  # a colour neither has seen
    # the view turned round (heading 180) sees the lawn south of it as ground and north of it nothing
    turned = GroundColours()
    turned.add_view(lab, px_from_enu, 0.0, 0.0, 180.0, grid, ground, building | ground)
    assert turned.probability(lab)[85, 100] == 0.5 and turned.building.sum() == building.sum()
