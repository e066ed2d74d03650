"""KDE consensus on hypothesis sets made from a known similarity and a stated noise model."""

import numpy as np
import pytest

from satsfm.alignment.baseline import robust_sim3_to_xy
from satsfm.consensus.kde import ConsensusConfig, Hypotheses, consensus
from satsfm.geo.angles import wrap_deg
from satsfm.geo.similarity import Similarity, fit_similarity

TRUTH = Similarity.from_yaw(3.7, 63.0, np.array([120.0, -40.0]))


def _walk(n: int, rng: np.random.Generator, straight: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Levelled centres (model units) and yaws of a walk: a loop, or a nearly straight street."""
    s = np.linspace(0, 1, n)
    if straight:
        q = np.stack([s * 30.0, 0.3 * np.sin(6 * s)], -1)
    else:
        q = np.stack([12 * np.cos(2 * np.pi * s), 9 * np.sin(2 * np.pi * s)], -1)
    return q + rng.normal(0, 0.05, q.shape), rng.uniform(-180, 180, n)


def _hypotheses(q, alpha, rng, *, k=5, p_true=0.6, p_doppel=0.0, recall=0.5, sigma_m=3.0, sigma_deg=5.0,
                half_extent_m=200.0):  # fmt: skip
    """Top-1: truth + noise with p_true, the look-alike place (truth turned 180 deg about (0, 80)) with
    p_doppel, else uniform; when the top-1 is wrong the truth is at a lower rank with p = recall."""
    n = len(q)
    true_p, true_h = TRUTH.apply(q), TRUTH.heading_deg(alpha)
    en = rng.uniform(-half_extent_m, half_extent_m, (n, k, 2)) + TRUTH.translation
    hd = rng.uniform(-180, 180, (n, k))
    kind = rng.uniform(size=n)
    noisy_p = true_p + rng.normal(0, sigma_m, (n, 2))
    noisy_h = true_h + rng.normal(0, sigma_deg, n)
    is_true = kind < p_true
    is_doppel = (kind >= p_true) & (kind < p_true + p_doppel)
    en[is_true, 0], hd[is_true, 0] = noisy_p[is_true], noisy_h[is_true]
    pivot = np.array([0.0, 80.0])
    en[is_doppel, 0] = 2 * pivot - noisy_p[is_doppel]
    hd[is_doppel, 0] = noisy_h[is_doppel] + 180.0
    lower = ~is_true & (rng.uniform(size=n) < recall)
    rank = rng.integers(1, k, n)
    en[lower, rank[lower]], hd[lower, rank[lower]] = noisy_p[lower], noisy_h[lower]
    return Hypotheses(en, wrap_deg(hd)), true_p, true_h


def _errors(result, q, alpha, true_p, true_h):
    est = result.similarity
    pos = np.linalg.norm(est.apply(q) - true_p, axis=1)
    head = np.abs(wrap_deg(est.heading_deg(alpha) - true_h))
    return pos, head


def test_recovers_the_similarity_through_40_percent_outliers():
    rng = np.random.default_rng(0)
    q, alpha = _walk(100, rng)
    hyps, true_p, true_h = _hypotheses(q, alpha, rng, p_true=0.6, recall=0.0)
    result = consensus(q, alpha, hyps)
    pos, head = _errors(result, q, alpha, true_p, true_h)
    print(f"median {np.median(pos):.2f} m, max {pos.max():.2f} m, heading max {head.max():.2f} deg, "
          f"scale {result.similarity.scale / TRUTH.scale:.4f}, confidence {result.confidence:.3f}, "
          f"inliers {result.inliers.sum()}")  # fmt: skip
    # the best any estimator can do: least squares on exactly the true top-1 hypotheses
    true_top1 = np.linalg.norm(hyps.east_north_m[:, 0] - true_p, axis=1) < 15.0
    oracle = fit_similarity(q[true_top1], hyps.east_north_m[true_top1, 0])
    oracle_max = np.linalg.norm(oracle.apply(q) - true_p, axis=1).max()
    print(f"oracle max {oracle_max:.2f} m")
    assert result.reliable
    assert np.median(pos) < 1.0 and pos.max() <= 1.1 * oracle_max and head.max() < 1.0
    assert abs(result.similarity.scale / TRUTH.scale - 1) < 0.01
    inliers = np.nonzero(result.inliers)[0]
    chosen = hyps.east_north_m[inliers, result.inlier_hypothesis[inliers]]
    assert len(inliers) >= 50 and np.linalg.norm(chosen - true_p[inliers], axis=1).max() < 12.0  # no outlier chosen

    outliers_only = Hypotheses(rng.uniform(-200, 200, (100, 5, 2)), rng.uniform(-180, 180, (100, 5)))
    bad = consensus(q, alpha, outliers_only)
    print(f"outliers only: confidence {bad.confidence:.3f}, {bad.reason}")
    assert not bad.reliable and bad.confidence < result.confidence / 4


def _baseline_errors(q, hyps, true_p, rng):
    """The top-1 baseline of `satsfm align`: pycolmap's robust Sim3 of the centres to the top-1 positions."""
    src = np.column_stack([q, rng.normal(0, 0.01, len(q))])  # levelled centres with SfM's 1 cm of height noise
    enu_from_level = robust_sim3_to_xy(src, hyps.east_north_m[:, 0], threshold_m=15.0)
    return np.linalg.norm(enu_from_level.apply(src)[:, :2] - true_p, axis=1)


def test_consensus_picks_the_true_place_over_a_coherent_look_alike():
    """Top-1: 30% true, 40% at one look-alike place, 30% uniform; the truth in the top 5 for 90%."""
    rng = np.random.default_rng(1)
    q, alpha = _walk(100, rng)
    hyps, true_p, true_h = _hypotheses(q, alpha, rng, p_true=0.3, p_doppel=0.4, recall=6 / 7)
    result = consensus(q, alpha, hyps)
    pos, _ = _errors(result, q, alpha, true_p, true_h)
    ours_p90, base_p90 = np.percentile(pos, 90), np.percentile(_baseline_errors(q, hyps, true_p, rng), 90)
    print(f"P90 ours {ours_p90:.2f} m, top-1 baseline {base_p90:.2f} m")
    assert result.reliable
    assert ours_p90 <= 0.5 * base_p90 and ours_p90 < 2.0


def test_clean_case_is_no_worse_than_the_top1_baseline():
    rng = np.random.default_rng(4)
    q, alpha = _walk(100, rng)
    hyps, true_p, true_h = _hypotheses(q, alpha, rng, p_true=0.9, recall=0.0)
    pos, _ = _errors(consensus(q, alpha, hyps), q, alpha, true_p, true_h)
    ours_p90, base_p90 = np.percentile(pos, 90), np.percentile(_baseline_errors(q, hyps, true_p, rng), 90)
    print(f"clean: P90 ours {ours_p90:.2f} m, top-1 baseline {base_p90:.2f} m")
    assert ours_p90 <= 1.05 * base_p90


def test_a_nearly_straight_walk_keeps_the_heading():
    """The levelled 4-DoF fit keeps the heading; a free Sim3 of the same centres to the hypotheses (with
    the satellite's constant height) leaves the roll about the street free, and the cameras tip."""
    rng = np.random.default_rng(2)
    q, alpha = _walk(40, rng, straight=True)
    hyps, true_p, true_h = _hypotheses(q, alpha, rng, p_true=0.8, recall=0.0)
    result = consensus(q, alpha, hyps)
    pos, head = _errors(result, q, alpha, true_p, true_h)
    # free Sim3 on the true top-1s: camera heights 0 +- 5 cm in the model, targets at 1.6 m +- 1 cm
    good = np.linalg.norm(hyps.east_north_m[:, 0] - true_p, axis=1) < 15.0
    src = np.column_stack([q, rng.normal(0, 0.05, len(q))])[good]
    dst = np.column_stack([hyps.east_north_m[good, 0], 1.6 + rng.normal(0, 0.01, good.sum())])
    sim3 = fit_similarity(src, dst)
    tilt_deg = np.degrees(np.arccos(np.clip(sim3.rotation[2, 2], -1, 1)))
    print(f"straight walk: 4-DoF median {np.median(pos):.2f} m, heading median {np.median(head):.2f} deg; "
          f"free Sim3 tips the model's up by {tilt_deg:.1f} deg")  # fmt: skip
    assert np.median(head) <= 1.0 and np.median(pos) < 1.5
    assert tilt_deg > 5.0


@pytest.mark.parametrize("case", ["two images", "coincident centres", "identical hypotheses", "nans"])
def test_degenerate_input_gives_a_flagged_result(case):
    rng = np.random.default_rng(3)
    q, alpha = _walk(20, rng)
    hyps, *_ = _hypotheses(q, alpha, rng)
    if case == "two images":
        q, alpha = q[:2], alpha[:2]
        hyps = Hypotheses(hyps.east_north_m[:2], hyps.heading_deg[:2])
    elif case == "coincident centres":
        q = np.zeros_like(q)
    elif case == "identical hypotheses":
        hyps = Hypotheses(np.full_like(hyps.east_north_m, 5.0), np.full_like(hyps.heading_deg, 30.0))
    else:
        hyps = Hypotheses(np.full_like(hyps.east_north_m, np.nan), hyps.heading_deg)
    result = consensus(q, alpha, hyps)
    assert not result.reliable and result.reason != "ok"
    assert len(result.inlier_hypothesis) == len(q)


def test_a_yaw_turns_north_to_east_and_composes_and_inverts():
    turn = Similarity.from_yaw(1.0, 90.0, np.zeros(2))
    assert np.allclose(turn.apply([0.0, 1.0]), [1.0, 0.0]) and turn.heading_deg(0.0) == 90.0
    both = TRUTH @ turn
    assert both.yaw_deg == pytest.approx(153.0) and both.scale == pytest.approx(3.7)
    points = np.array([[1.0, 2.0], [-3.0, 0.5]])
    assert np.allclose(both.inverse().apply(both.apply(points)), points)
    assert np.allclose(both.apply(points), TRUTH.apply(turn.apply(points)))
    assert consensus.__doc__ and ConsensusConfig().inlier_delta_m == 10.0


def test_few_right_hypotheses_among_many_wrong_still_find_the_origin():
    """The classical matcher's regime: 20% of images hold a right hypothesis (3 m noise, any rank), the
    rest and every other rank are wrong, a third of the wrong ones with a heading that agrees with the
    rotation. Pairs of wrong hypotheses then outvote the scale, and only trying several scale modes for
    the origin finds the right one."""
    rng = np.random.default_rng(3)
    q, alpha = _walk(40, rng)
    true_p, true_h = TRUTH.apply(q), TRUTH.heading_deg(alpha)
    en = rng.uniform(-150, 150, (40, 5, 2)) + TRUTH.translation
    hd = np.where(rng.uniform(size=(40, 5)) < 1 / 3, true_h[:, None] + rng.normal(0, 5, (40, 5)),
                  rng.uniform(-180, 180, (40, 5)))  # fmt: skip
    right = rng.choice(40, 8, replace=False)
    rank = rng.integers(0, 5, 8)
    en[right, rank] = true_p[right] + rng.normal(0, 3.0, (8, 2))
    hd[right, rank] = true_h[right] + rng.normal(0, 5.0, 8)
    hyps = Hypotheses(en, wrap_deg(hd))
    errors = {}
    for candidates in (1, 16):
        result = consensus(q, alpha, hyps, ConsensusConfig(scale_candidates=candidates))
        errors[candidates] = float(np.median(np.linalg.norm(result.similarity.apply(q) - true_p, axis=1)))
        inliers = set(np.nonzero(result.inliers)[0].tolist())
        print(
            f"{candidates} scale candidate(s): median {errors[candidates]:.1f} m, "
            f"{len(inliers & set(right.tolist()))} of the 8 right images among {len(inliers)} inliers"
        )
    assert errors[16] < 3.0 and errors[1] > 10.0


def test_a_right_angle_rotation_that_outvotes_the_truth_is_not_taken():
    """Streets crossing at right angles: most images also hold a hypothesis turned by 90 deg (scattered,
    but agreeing on the rotation) and outweigh the images with a right one; only a second rotation
    candidate finds the truth."""
    rng = np.random.default_rng(5)
    q, alpha = _walk(12, rng)
    true_p, true_h = TRUTH.apply(q), TRUTH.heading_deg(alpha)
    en = rng.uniform(-150, 150, (12, 3, 2)) + TRUTH.translation
    hd = rng.uniform(-180, 180, (12, 3))
    right = np.arange(0, 12, 2)
    en[right, 0] = true_p[right] + rng.normal(0, 1.0, (6, 2))
    hd[right, 0] = true_h[right] + rng.normal(0, 2.0, 6)
    turned = np.arange(12) != 11
    hd[turned, 1] = true_h[turned] + 90.0 + rng.normal(0, 2.0, turned.sum())
    hyps = Hypotheses(en, wrap_deg(hd))
    errors = {}
    for candidates in (1, 3):
        result = consensus(q, alpha, hyps, ConsensusConfig(rotation_candidates=candidates))
        pos = np.linalg.norm(result.similarity.apply(q) - true_p, axis=1) if result.similarity else [np.inf]
        errors[candidates] = (float(np.median(pos)), result.reliable)
        print(f"{candidates} rotation candidate(s): median {errors[candidates][0]:.1f} m, {result.reason}")
    assert errors[3][0] < 2.0 and errors[3][1]
    assert errors[1][0] > 10.0 or not errors[1][1]


def _positions(q, rng, *, sigma_m, p_true, stated_sigma_m):
    """One position-only hypothesis per image (a phone's fix): truth + noise of ``sigma_m`` per axis with
    p_true, else 50-500 m away in a uniform direction."""
    n = len(q)
    en = TRUTH.apply(q) + rng.normal(0, sigma_m, (n, 2))
    wrong = rng.uniform(size=n) >= p_true
    away = rng.uniform(50, 500, n) * np.exp(1j * rng.uniform(0, 2 * np.pi, n))
    en[wrong] += np.stack([away.real, away.imag], -1)[wrong]
    return Hypotheses(en[:, None, :], np.full((n, 1), np.nan), np.full((n, 1), stated_sigma_m)), wrong


@pytest.mark.parametrize("straight", [False, True])
def test_position_only_hypotheses_recover_the_similarity_through_40_percent_outliers(straight):
    rng = np.random.default_rng(7)
    q, alpha = _walk(60, rng, straight=straight)
    hyps, wrong = _positions(q, rng, sigma_m=5.0, p_true=0.6, stated_sigma_m=5.0)
    result = consensus(q, alpha, hyps)
    est = result.similarity
    pos = np.linalg.norm(est.apply(q) - TRUTH.apply(q), axis=1)
    yaw_err = abs(float(wrap_deg(est.yaw_deg - TRUTH.yaw_deg)))
    print(f"straight={straight}: {wrong.sum()} of 60 wrong; median {np.median(pos):.2f} m, max {pos.max():.2f} m, "
          f"yaw {yaw_err:.2f} deg, scale {est.scale / TRUTH.scale:.4f}, inliers {result.inliers.sum()}, "
          f"confidence {result.confidence:.2f}")  # fmt: skip
    assert result.reliable
    assert 0.3 <= wrong.mean() <= 0.5
    assert np.median(pos) < 2.0 and pos.max() < 5.0 and yaw_err < 3.0
    assert abs(est.scale / TRUTH.scale - 1) < 0.03
    assert not result.inliers[wrong].any() and result.inliers[~wrong].mean() > 0.95


def test_position_only_hypotheses_pool_with_headed_ones():
    """More than half the images have their top-1 cross-view hypothesis on the look-alike place (turned
    180 deg): the headed votes alone put the walk there; fixes of 8 m (20% of them wrong) settle it."""
    rng = np.random.default_rng(3)
    q, alpha = _walk(60, rng)
    headed, true_p, _ = _hypotheses(q, alpha, rng, k=3, p_true=0.45, p_doppel=0.55, recall=0.0)
    alone = consensus(q, alpha, headed)
    assert np.median(np.linalg.norm(alone.similarity.apply(q) - true_p, axis=1)) > 100.0
    fixes, _ = _positions(q, rng, sigma_m=8.0, p_true=0.8, stated_sigma_m=8.0)
    pooled = Hypotheses(
        np.concatenate([headed.east_north_m, fixes.east_north_m], axis=1),
        np.concatenate([headed.heading_deg, fixes.heading_deg], axis=1),
        np.concatenate([np.zeros((60, 3)), fixes.sigma_m], axis=1),
        np.concatenate([np.broadcast_to(np.arange(3), (60, 3)), np.zeros((60, 1), int)], axis=1),
    )
    result = consensus(q, alpha, pooled)
    pos = np.linalg.norm(result.similarity.apply(q) - true_p, axis=1)
    print(f"pooled: median {np.median(pos):.2f} m, max {pos.max():.2f} m, confidence {result.confidence:.2f}")
    assert result.reliable and np.median(pos) < 1.5 and pos.max() < 3.0


def test_calibrated_probabilities_weigh_pooled_sources_on_one_scale():
    """Each image has two hypotheses, each the top-1 of its own source: the truth (3 m noise) and a
    look-alike place 40 m east of it. By rank they tie; the calibrated probabilities decide, relative to
    the image's most probable, whichever way they point."""
    rng = np.random.default_rng(4)
    q, alpha = _walk(30, rng)
    true_p, true_h = TRUTH.apply(q), TRUTH.heading_deg(alpha)
    en = np.stack([true_p + rng.normal(0, 3.0, true_p.shape), true_p + [40.0, 0.0]], axis=1)
    hd = wrap_deg(np.stack([true_h + rng.normal(0, 5.0, 30), true_h], axis=1))
    rank = np.zeros((30, 2), int)
    for probability, east_m in (([0.6, 0.2], 0.0), ([0.15, 0.45], 40.0)):
        hyps = Hypotheses(en, hd, rank=rank, probability=np.tile(probability, (30, 1)))
        weights = hyps.prior_weight(0.8)
        assert np.allclose(weights.max(axis=1), 1.0) and np.allclose(weights.min(axis=1), 1 / 3)
        result = consensus(q, alpha, hyps)
        offset = result.similarity.apply(q) - true_p
        assert result.reliable and np.abs(np.median(offset, axis=0) - [east_m, 0.0]).max() < 1.5


def test_a_stated_uncertainty_weighs_the_least_squares_by_its_inverse_variance():
    """Half the images of a walk have one right hypothesis 0.3 m off (stating 0.3 m), the other half one 3 m
    off and biased 3 m east (stating 3 m). Unstated, both halves pull the fit alike; stated, the precise
    half holds it."""
    rng = np.random.default_rng(5)
    q, alpha = _walk(40, rng)
    true_p, true_h = TRUTH.apply(q), TRUTH.heading_deg(alpha)
    precise = np.arange(40) % 2 == 0
    sigma_m = np.where(precise, 0.3, 3.0)
    en = true_p + np.where(precise[:, None], 0.0, [3.0, 0.0]) + rng.normal(0, 1, true_p.shape) * sigma_m[:, None]
    hd = wrap_deg(true_h + rng.normal(0, 2.0, 40))
    errors = {}
    for stated in (False, True):
        hyps = Hypotheses(en[:, None], hd[:, None], sigma_m[:, None] if stated else None)
        result = consensus(q, alpha, hyps)
        assert result.reliable
        errors[stated] = float(np.median(np.linalg.norm(result.similarity.apply(q) - true_p, axis=1)))
    print(f"median error: unstated {errors[False]:.2f} m, stated {errors[True]:.2f} m")
    assert errors[True] < 0.5 < 1.0 < errors[False]
