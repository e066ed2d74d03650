"""The score calibration: a monotone map from a backend's score to the chance of lying within 5 m."""

import json

import numpy as np
import pytest

from satsfm.crossview.calibration import (
    OWN_GRAVITY,
    SFM_GRAVITY,
    Calibration,
    condition_of,
    fit_score_map,
    read_calibration,
    right_spread_m,
    write_calibration,
)
from satsfm.errors import SatsfmError


def _labelled(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Scores ~ N(0, 1), right with probability sigmoid(2 score)."""
    rng = np.random.default_rng(seed)
    scores = rng.normal(0.0, 1.0, n)
    return scores, rng.uniform(size=n) < 1.0 / (1.0 + np.exp(-2.0 * scores))


def test_the_map_never_falls_and_finds_the_chance_of_being_right():
    scores, right = _labelled(4000, 0)
    score_map = fit_score_map(scores, right)
    grid = np.linspace(-4.0, 4.0, 801)
    probability = score_map.probability(grid)
    assert np.all(np.diff(probability) >= 0.0)
    assert probability[0] > 0.0 and probability[-1] < 1.0
    for s in (-1.0, 0.0, 1.0):
        assert abs(float(score_map.probability(s)) - 1.0 / (1.0 + np.exp(-2.0 * s))) < 0.08
    assert score_map.hypotheses == 4000 and score_map.right == int(right.sum())


def test_scores_that_do_not_rank_the_right_first_give_one_flat_probability():
    """Right exactly when the score is low: pooling leaves one block, its share smoothed."""
    scores = np.arange(20.0)
    score_map = fit_score_map(scores, scores < 5)
    assert score_map.probabilities == pytest.approx(((5 + 1) / (20 + 2),))
    assert float(score_map.probability(-100.0)) == float(score_map.probability(100.0))


def test_the_spread_is_the_right_hypotheses_error_per_axis():
    """Right ones 1 m and 2 m off (rms sqrt(2.5) m, over sqrt(2) per axis), the wrong one not counted."""
    assert right_spread_m(np.array([1.0, 2.0, 1.0, 2.0, 40.0])) == pytest.approx(np.sqrt(2.5 / 2))
    assert right_spread_m(np.array([6.0, 40.0])) == 0.0


def test_a_calibration_file_round_trips_and_a_foreign_one_is_refused(tmp_path):
    maps = {condition: {name: fit_score_map(*_labelled(300, 2 * k + seed), spread_m=0.5 + seed) for seed, name in
            enumerate(("classical", "learned"))} for k, condition in enumerate((OWN_GRAVITY, SFM_GRAVITY))}  # fmt: skip
    calibration = Calibration(maps, {"classical": {"top_k": 5}, "learned": {"top_k": 5}}, ("campus-120",))
    back = read_calibration(write_calibration(tmp_path / "cal" / "calibration.json", calibration).parent)
    assert back == calibration and back.score_map("learned", SFM_GRAVITY).spread_m == 1.5
    for condition in (OWN_GRAVITY, SFM_GRAVITY):
        expected = float(maps[condition]["learned"].probability(0.5))
        assert back.probability("learned", 0.5, condition) == pytest.approx(expected)
    assert back.probability("learned", 0.5, OWN_GRAVITY) != back.probability("learned", 0.5, SFM_GRAVITY)
    assert condition_of(None) == OWN_GRAVITY and condition_of((-6.0, 0.5)) == SFM_GRAVITY
    with pytest.raises(SatsfmError, match="no sfm-gravity map for backend 'simulated'"):
        back.probability("simulated", 0.0, SFM_GRAVITY)
    (tmp_path / "other.json").write_text(json.dumps({"version": 2, "images": {}}))
    with pytest.raises(SatsfmError, match="not a satsfm score calibration"):
        read_calibration(tmp_path / "other.json")
    with pytest.raises(SatsfmError, match="not found"):
        read_calibration(tmp_path / "nowhere")
