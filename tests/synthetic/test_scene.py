import numpy as np
import pytest

from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.layouts import build_layout
from satsfm.synthetic.scene import LOOP_HALF_M, Loop


class TestLoop:
    def test_closed_continuous_with_unit_tangents(self):
        loop = Loop(10.0, -5.0)
        s = np.linspace(0.0, loop.length_m, 2001)
        xy, tangent = loop.point_at(s)
        np.testing.assert_allclose(xy[0], xy[-1], atol=1e-9)  # closed
        steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        np.testing.assert_allclose(steps, loop.length_m / 2000, rtol=1e-4)  # uniform in arc length (chords)
        np.testing.assert_allclose(np.linalg.norm(tangent, axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(np.diff(xy, axis=0) / steps[:, None], tangent[:-1], atol=0.01)
        # Counter-clockwise: positive signed area; the path stays within the sidewalk square.
        x, y = xy[:, 0] - 10.0, xy[:, 1] + 5.0
        assert 0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) > 0
        assert np.abs(np.stack([x, y])).max() == pytest.approx(LOOP_HALF_M, abs=1e-9)

    def test_starts_at_the_south_side_heading_east(self):
        xy, tangent = Loop(0.0, 0.0).point_at(np.array([0.0]))
        assert xy[0, 1] == pytest.approx(-LOOP_HALF_M) and tangent[0] == pytest.approx([1.0, 0.0])


class TestLayouts:
    def test_campus_has_two_doppelganger_pairs_facing_opposite_streets(self):
        layout = build_layout(SynthConfig(scenario="campus", half_extent_m=60.0))
        groups = layout.doppelganger_groups
        assert len(groups) == 2 and all(len(g) == 2 for g in groups)
        for a, b in groups:
            ba, bb = layout.buildings[a], layout.buildings[b]
            assert abs((ba.yaw_deg - bb.yaw_deg) % 360.0 - 180.0) < 1e-9  # turned by 180 deg
            assert np.hypot(ba.cx + bb.cx, ba.cy + bb.cy) < 1e-9  # point-symmetric about the block centre

    def test_two_zones_share_nothing(self):
        layout = build_layout(SynthConfig(scenario="two-zones", half_extent_m=134.0))
        zones = {b.zone for b in layout.buildings}
        assert zones == {-1, 0, 1} and len(layout.loops) == 2  # -1: the divider between the zones
        assert not layout.doppelganger_groups
        styles = [{b.style for b in layout.buildings if b.zone == z} for z in (0, 1)]
        assert not styles[0] & styles[1]

    def test_buildings_do_not_overlap(self):
        layout = build_layout(SynthConfig(scenario="large", seed=4))
        boxes = [(b.footprint_xy.min(0), b.footprint_xy.max(0)) for b in layout.buildings]
        for i, (lo_i, hi_i) in enumerate(boxes):
            for lo_j, hi_j in boxes[i + 1 :]:
                assert (hi_i <= lo_j).any() or (hi_j <= lo_i).any()
