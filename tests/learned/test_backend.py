"""The learned backend's hand-over from the retriever to the fine matcher: the retriever's logits read at the
fine matcher's headings and feature pixels."""

import numpy as np
import pytest

from satsfm.learned.backend import Embedded, feature_enu_m, logits_on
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
