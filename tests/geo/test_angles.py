import numpy as np
import pytest

from satsfm.geo.angles import angle_diff_deg, mean_angle_deg


@pytest.mark.parametrize(
    ("angles", "mean"), [([350.0, 10.0], 0.0), ([170.0, -170.0], 180.0), ([10.0, 20.0, 30.0], 20.0), ([-90.0], -90.0)]
)
def test_the_mean_angle_is_taken_on_the_circle(angles, mean):
    assert abs(angle_diff_deg(mean_angle_deg(angles), mean)) < 1e-9
    assert abs(angle_diff_deg(mean_angle_deg(np.asarray(angles) + 720.0), mean)) < 1e-9
