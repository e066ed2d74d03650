"""The ground map learns which satellite pixels and colours are open ground and which are buildings from
where a placed view sees each."""

import numpy as np
import pytest

from satsfm.crossview.bev import BevGrid
from satsfm.crossview.groundmap import GroundMap, lab_of, view_sightings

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
    colours = GroundMap()
    lab = lab_of(rgb)
    colours.add(view_sightings(0, lab, px_from_enu, 0.0, 0.0, 0.0, grid, ground, building | ground))
    assert colours.images == 1
    assert colours.ground.sum() == ground.sum() and colours.building.sum() == building.sum()
    p = colours.probability(0, lab)
    assert p[150, 150] > 0.99  # lawn
    assert p[85, 100] < 0.01  # the middle of the roof
    assert p[5, 5] == 0.5  # a colour neither has seen
    # the view turned round (heading 180) sees the lawn south of it as ground and north of it nothing
    turned = GroundMap()
    turned.add(view_sightings(0, lab, px_from_enu, 0.0, 0.0, 180.0, grid, ground, building | ground))
    assert turned.probability(0, lab)[85, 100] == 0.5 and turned.building.sum() == building.sum()


def test_where_views_looked_the_map_holds_what_they_saw_and_elsewhere_the_colour():
    # roof-coloured patches: a roof 6-9 m north of a camera at the centre, red paving 1-4 m ahead of a
    # second camera 30 m south, both facing north, and a patch no view sees
    rgb = np.full((200, 200, 3), LAWN, np.uint8)
    rgb[82:88, 90:110] = ROOF  # rows 82-87: 6-9 m north
    rgb[152:158, 94:106] = ROOF  # rows 152-157: 1-4 m north of (0, -30)
    rgb[100:106, 180:190] = ROOF  # never under a view
    px_from_enu = np.array([[2.0, 0.0, 99.5], [0.0, -2.0, 99.5]])
    grid = BevGrid(half_width_m=4.0, near_m=0.0, far_m=9.0, resolution_m=0.5)
    forward_m = grid.cell_xy()[..., 1]
    lab = lab_of(rgb)
    ground_map = GroundMap(colour_weight=1.0)  # the colour counts as one sighting
    ground_map.add(
        view_sightings(0, lab, px_from_enu, 0.0, 0.0, 0.0, grid, forward_m < 6.0, np.ones_like(forward_m, bool))
    )
    ground_map.add(view_sightings(0, lab, px_from_enu, 0.0, -30.0, 0.0, grid, forward_m < 9.0, forward_m < 9.0))
    assert ground_map.sightings[0].sum() == 2 * forward_m.size  # each cell of each view on one pixel
    p = ground_map.probability(0, lab)
    by_colour = p[102, 185]  # 96 roof cells of 96 building, 72 paving cells of 480 ground: 0.13
    assert 0.05 < by_colour < 0.25
    assert p[85, 100] == pytest.approx(by_colour / 2)  # the roof, seen once as building
    assert p[155, 100] == pytest.approx((1 + by_colour) / 2)  # the paving, seen once as ground
    assert p[180, 40] > 0.99  # lawn no view saw: its colour's
    assert ground_map.probability(1, lab)[155, 100] == by_colour  # another raster: nothing seen there
