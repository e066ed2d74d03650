"""The learned backend's placements (ranked by the retriever's probability about them) and its hand-over from
the retriever to the fine matcher: the retriever's logits read at the fine matcher's headings and feature
pixels."""

import numpy as np
import pytest

from satsfm.errors import SatsfmError
from satsfm.learned.backend import Embedded, feature_enu_m, logits_on, placements
from satsfm.learned.config import LearnedConfig
from satsfm.learned.data import EnuImage


def embedded(shape: tuple[int, int], resolution_m: float) -> Embedded:
    """A feature grid of ``shape`` over an ENU image of ``resolution_m`` whose corner is at (-50, 40) m."""
    height, width = 4 * shape[0], 4 * shape[1]
    image = EnuImage(np.zeros((height, width, 3), np.float32), np.ones((height, width), bool), -50.0, 40.0,
                     resolution_m)  # fmt: skip
    return Embedded("site", image, None, None, np.ones(shape, bool))


def test_the_retrievers_logits_at_finer_headings_are_interpolated_around_the_circle():
    grid = embedded((5, 6), 0.5)
    logits = np.random.default_rng(0).normal(size=(16, 5, 6))
    logits[5, 2, 3] = 10.0
    fine = logits_on(logits, grid, grid, 48)
    assert fine.shape == (48, 5, 6)
    assert np.unravel_index(int(np.argmax(fine)), fine.shape) == (15, 2, 3)
    np.testing.assert_allclose(fine[::3], logits)  # every third heading is one of the retriever's
    np.testing.assert_allclose(fine[16], 2 / 3 * logits[5] + 1 / 3 * logits[6])
    np.testing.assert_allclose(fine[47], 1 / 3 * logits[15] + 2 / 3 * logits[0])  # 352.5 deg: between 337.5 and 0


def test_on_a_coarser_grid_each_feature_pixel_takes_the_retrievers_nearest():
    source, target = embedded((40, 40), 0.5), embedded((18, 18), 1.0)
    east, _ = feature_enu_m(source.image, (40, 40))
    logits = np.broadcast_to(east, (4, 40, 40))  # each pixel's logit: its east (m)
    target_east, _ = feature_enu_m(target.image, (18, 18))
    on_target = logits_on(logits, source, target, 4)
    assert on_target.shape == (4, 18, 18)
    assert np.abs(on_target - target_east).max() <= 1.0 + 1e-9  # half a source feature pixel (2 m)
    assert np.abs(on_target - target_east).max() == pytest.approx(1.0)  # and not exactly on it: nearest, not linear


def test_a_placement_is_worth_the_probability_about_it_not_its_sharpest_peak():
    grid = embedded((20, 20), 0.5)  # feature pixels 2 m apart
    east, north = feature_enu_m(grid.image, (20, 20))
    logits = np.zeros((16, 20, 20))
    logits[3, 4, 4] = 5.0  # one sharp peak
    logits[7, 12:15, 12:15] = 4.0  # a lower plateau: rows and columns 12-14
    conf = LearnedConfig(peak_separation_m=10.0)  # the default radius 4 m: the plateau's 9 pixels
    found, confidence = placements(logits, grid, 2, conf)
    (e0, n0, t0, _), (e1, n1, t1, _) = found
    assert east[0, 12] <= e0 <= east[0, 14] and north[14, 0] <= n0 <= north[12, 0] and t0 == 157.5  # on the plateau
    assert (e1, n1, t1) == (east[4, 4], north[4, 4], 67.5)  # the peak itself, not where its worth first peaks
    total = 9 * (np.exp(4.0) + 15) + np.exp(5.0) + 15 + 16 * (400 - 10)  # the softmax's sum, headings summed
    assert np.exp(found[0][3]) == pytest.approx(9 * (np.exp(4.0) + 15) / total + 4 * 16 / total, rel=1e-5)
    assert found[0][3] > found[1][3]
    probability = np.exp(logits).sum(axis=0) / total
    assert probability.sum() == pytest.approx(1.0)
    near = np.hypot(east - e0, north - n0) < 10.0
    assert confidence == pytest.approx(probability[near].sum(), rel=1e-6)
    sharp, _ = placements(logits, grid, 2, LearnedConfig(peak_separation_m=10.0, placement_radius_m=0.0))
    assert sharp[0][:3] == (east[4, 4], north[4, 4], 67.5)  # by its own pixel alone the peak comes first
    assert east[0, 12] <= sharp[1][0] <= east[0, 14] and north[14, 0] <= sharp[1][1] <= north[12, 0]
    with pytest.raises(SatsfmError, match="placement-radius-m"):
        LearnedConfig(placement_radius_m=-1.0)
