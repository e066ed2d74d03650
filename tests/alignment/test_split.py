"""Recursive splitting of a submodel that glues two sub-scenes with a wrong relative transform."""

import numpy as np
import pytest

from satsfm.alignment.split import AlignConfig, Covisibility, align_with_splits
from satsfm.consensus.kde import ConsensusConfig, Hypotheses
from satsfm.geo.angles import wrap_deg
from satsfm.geo.similarity import Similarity

TRUTH = Similarity.from_yaw(2.0, 30.0, np.array([50.0, 20.0]))


def _scene(rng, n, offset):
    s = np.linspace(0, 1, n)
    return np.stack([offset[0] + 10 * s, offset[1] + 3 * np.sin(4 * s)], -1), rng.uniform(-180, 180, n)


@pytest.mark.parametrize(("n_a", "n_b", "min_confidence"), [(60, 30, 0.25), (45, 45, 0.3)])
def test_glued_sub_scenes_are_split_and_both_aligned(n_a, n_b, min_confidence):
    """60 + 30: the consensus follows the larger half. 45 + 45 with a stricter confidence: too weak over
    the whole submodel (0.28 < 0.3), it is judged on its coherent half (0.43)."""
    rng = np.random.default_rng(0)
    n = n_a + n_b
    q_a, yaw_a = _scene(rng, n_a, (0.0, 0.0))
    q_b, yaw_b = _scene(rng, n_b, (40.0, 10.0))  # truly here (levelled units)
    truth_q = np.concatenate([q_a, q_b])
    yaw = np.concatenate([yaw_a, yaw_b])
    # SfM glued B onto A wrongly: B turned by 180 deg about (5, 0) (a look-alike facade pair)
    glued_b = 2 * np.array([5.0, 0.0]) - q_b
    glued_yaw_b = yaw_b + 180.0
    q = np.concatenate([q_a, glued_b])
    yaw_model = np.concatenate([yaw_a, glued_yaw_b])
    true_p = TRUTH.apply(truth_q)
    true_h = TRUTH.heading_deg(yaw)
    en = true_p[:, None, :] + rng.normal(0, 3.0, (n, 3, 2))
    en[:, 1:] = rng.uniform(-150, 150, (n, 2, 2)) + TRUTH.translation  # ranks 2-3: uniform outliers
    hd = wrap_deg(true_h[:, None] + rng.normal(0, 5.0, (n, 3)))
    hd[:, 1:] = rng.uniform(-180, 180, (n, 2))
    conf = AlignConfig(consensus=ConsensusConfig(min_confidence=min_confidence))
    parts = align_with_splits(q, yaw_model, Hypotheses(en, hd), conf)
    assert [p.path for p in parts] == ["0", "0.1"]
    assert {frozenset(p.images) for p in parts} == {frozenset(range(n_a)), frozenset(range(n_a, n))}
    assert not parts[1].inherited
    for part in parts:
        est = part.similarity.apply(q[part.images])
        error = np.linalg.norm(est - true_p[part.images], axis=1)
        print(f"part {part.path}: {len(part.images)} images, median error {np.median(error):.2f} m")
        assert np.median(error) <= 2.0


def test_scattered_bad_hypotheses_stay_with_their_submodel_flagged():
    rng = np.random.default_rng(1)
    q, yaw = _scene(rng, 50, (0.0, 0.0))
    true_p = TRUTH.apply(q)
    en = true_p[:, None, :] + rng.normal(0, 2.0, (50, 1, 2))
    hd = TRUTH.heading_deg(yaw)[:, None] + rng.normal(0, 3.0, (50, 1))
    bad = rng.choice(50, 6, replace=False)
    en[bad, 0] = rng.uniform(-300, 300, (6, 2))  # no agreeing hypothesis at all
    parts = align_with_splits(q, yaw, Hypotheses(en, wrap_deg(hd)))
    assert len(parts) == 2 and parts[1].inherited and parts[1].outlier.all()
    assert set(parts[1].images) == set(bad)
    assert parts[1].similarity is parts[0].similarity
    # a submodel whose levelled geometry is not to be carried (its up untrusted): they get no similarity
    uncarried = align_with_splits(q, yaw, Hypotheses(en, wrap_deg(hd)), carry_outliers=False)
    assert [set(p.images) for p in uncarried] == [set(p.images) for p in parts]
    assert uncarried[1].similarity is None and not uncarried[1].inherited and uncarried[1].outlier.all()
    assert uncarried[0].similarity.scale == parts[0].similarity.scale


def test_a_split_part_that_agrees_only_at_another_scale_keeps_its_parents_similarity():
    """The outliers' hypotheses agree among themselves, but only under a similarity at a third of the
    submodel's scale: a coincidence, not a piece of the same reconstruction placed elsewhere."""
    rng = np.random.default_rng(2)
    q, yaw = _scene(rng, 50, (0.0, 0.0))
    true_p, true_h = TRUTH.apply(q), TRUTH.heading_deg(yaw)
    en = true_p[:, None, :] + rng.normal(0, 1.0, (50, 1, 2))
    hd = true_h[:, None] + rng.normal(0, 2.0, (50, 1))
    odd = np.arange(38, 50)
    elsewhere = Similarity.from_yaw(TRUTH.scale / 3, TRUTH.yaw_deg, np.array([-120.0, 90.0]))
    en[odd, 0] = elsewhere.apply(q[odd]) + rng.normal(0, 1.0, (12, 2))
    for ratio, inherited in ((1.1, True), (4.0, False)):
        parts = align_with_splits(q, yaw, Hypotheses(en, wrap_deg(hd)), AlignConfig(max_part_scale_ratio=ratio))
        assert [p.path for p in parts] == ["0", "0.1"] and set(parts[1].images) == set(odd)
        assert parts[1].inherited == inherited
        if inherited:
            assert parts[1].similarity is parts[0].similarity and "not the parent's" in parts[1].reason


def test_a_split_part_at_another_scale_that_is_a_region_of_its_own_gets_its_own_similarity():
    """The same outliers, at a third of the submodel's scale: a region of the reconstruction of its own
    (a piece glued on by look-alikes, or drifted) gets its own similarity; images whose points the rest
    observe too (interleaved with it) keep their parent's."""
    rng = np.random.default_rng(2)
    q, yaw = _scene(rng, 50, (0.0, 0.0))
    odd = np.arange(38, 50)
    elsewhere = Similarity.from_yaw(TRUTH.scale / 3, TRUTH.yaw_deg, np.array([-120.0, 90.0]))
    true_p = TRUTH.apply(q)
    true_p[odd] = elsewhere.apply(q[odd])
    true_h = TRUTH.heading_deg(yaw)
    en = true_p[:, None, :] + rng.normal(0, 1.0, (50, 1, 2))
    hd = true_h[:, None] + rng.normal(0, 2.0, (50, 1))
    # the rest observe points 0-299; each outlier 0-199 and points of their region's own, in windows that
    # overlap from image to image (tracks of several images)
    for n_own, inherited in ((150, False), (10, True)):
        observed = [frozenset(range(300))] * 38
        observed += [frozenset(range(200)) | frozenset(range(1000 + 2 * k, 1000 + 2 * k + n_own)) for k in range(12)]
        cov = Covisibility(tuple(observed))
        assert cov.shared_fraction(odd) == pytest.approx(200 / (200 + 22 + n_own))  # 0.54 and 0.86
        parts = align_with_splits(q, yaw, Hypotheses(en, wrap_deg(hd)), covisibility=cov)
        assert [p.path for p in parts] == ["0", "0.1"] and set(parts[1].images) == set(odd)
        assert parts[1].inherited == inherited
        if inherited:
            assert parts[1].similarity is parts[0].similarity and "of its points seen by the rest" in parts[1].reason
        else:
            # a piece 2.4 units long with 1 m noise pins its scale loosely (0.12 here), its place well
            assert parts[1].similarity is not parts[0].similarity and not parts[1].outlier.any()
            placed = parts[1].similarity.apply(q[odd])
            assert np.linalg.norm(placed - true_p[odd], axis=1).max() <= 2.0


def _glued_street(rng):
    """40 views placed right and 12 that SfM glued onto their look-alike twin (turned 180 deg about the
    block's centre): levelled centres and yaws, the truth's positions, hypotheses ``(52, 3)`` (top-1, a
    second, a third column for fixes: empty), the glued views and the six of them (every other one)
    whose top-1 is right, their twin second (the other six the reverse)."""
    q, yaw = _scene(rng, 52, (0.0, 0.0))
    q[:, 0] *= 4.0  # a 40-unit street
    glued = np.arange(40, 52)
    top1_right, second = glued[::2], glued[1::2]  # the others' top-1 is the twin
    truth_q, truth_yaw = q.copy(), yaw.copy()
    truth_q[glued] = 2 * np.array([20.0, 8.0]) - q[glued]  # truly on the other side of the block
    truth_yaw[glued] = yaw[glued] + 180.0
    true_p, true_h = TRUTH.apply(truth_q), TRUTH.heading_deg(truth_yaw)
    twin_p, twin_h = TRUTH.apply(q), TRUTH.heading_deg(yaw)  # where the glued model puts them
    en = np.full((52, 3, 2), np.nan)
    hd = np.full((52, 3), np.nan)
    en[:, 0], hd[:, 0] = true_p + rng.normal(0, 1.0, (52, 2)), true_h + rng.normal(0, 2.0, 52)
    en[:, 1], hd[:, 1] = rng.uniform(-150, 150, (52, 2)) + TRUTH.translation, rng.uniform(-180, 180, 52)
    en[glued, 1], hd[glued, 1] = twin_p[glued], twin_h[glued]
    en[second, :2], hd[second, :2] = en[second, 1::-1].copy(), hd[second, 1::-1].copy()
    return q, yaw, true_p, en, hd, glued, top1_right


def _placement_errors(q, yaw, hyps, conf, true_p):
    """The parts, and each image's distance (m) from its truth where its part puts it."""
    parts = align_with_splits(q, yaw, hyps, conf)
    placed = np.full((len(q), 2), np.nan)
    for part in parts:
        placed[part.images] = part.similarity.apply(q[part.images])
    print(f"parts {[(p.path, len(p.images), p.reason[:30]) for p in parts]}")
    return parts, np.linalg.norm(placed - true_p, axis=1)


def test_images_whose_top_1_disagrees_leave_a_look_alike_placement():
    """The glued street without fixes: every image has a hypothesis that agrees with where the submodel
    puts it, so without the rule none is an outlier and the six glued views whose top-1 is right stay
    about 40 m off; with it, they split off, agree among themselves and land within 5 m. The six whose
    top-1 is the twin and the 40 stay with the submodel, unflagged, the 40 within 5 m; three of the 40
    whose top-1 is off on its own (their second right) go back to the submodel unflagged."""
    rng = np.random.default_rng(4)
    q, yaw, true_p, en, hd, glued, top1_right = _glued_street(rng)
    lone = np.array([3, 17, 29])
    en[lone, :2], hd[lone, :2] = en[lone, 1::-1].copy(), hd[lone, 1::-1].copy()
    hyps = Hypotheses(en[:, :2], wrap_deg(hd[:, :2]))
    _, off = _placement_errors(q, yaw, hyps, AlignConfig(outlier_by_top1=False), true_p)
    parts, on = _placement_errors(q, yaw, hyps, AlignConfig(), true_p)
    assert off[top1_right].min() >= 30.0
    assert on[top1_right].max() <= 5.0 and on[:40].max() <= 5.0
    own = [p for p in parts if set(top1_right) <= set(p.images)]
    assert len(own) == 1 and own[0].path != "0" and not own[0].inherited and not own[0].outlier.any()
    assert set(lone) | set(glued[1::2]) <= set(parts[0].images) and not parts[0].outlier.any()


def test_images_whose_fix_and_top_1_disagree_leave_a_look_alike_placement():
    """The glued street: the six glued views whose top-1 is right carry a phone fix (8 m, 1-sigma) at the
    truth, and so do half of the 40, a fifth of those fixes 50-500 m off. With the top-1 rule off (the
    test above), without the fix rule none is an outlier and the six stay about 40 m off; with it, they
    split off and land within 5 m, and the 40 all stay within 5 m."""
    rng = np.random.default_rng(3)
    q, yaw, true_p, en, hd, glued, top1_right = _glued_street(rng)
    sigma = np.zeros((52, 3))
    rank = np.tile([0, 1, 0], (52, 1))
    with_fix = np.concatenate([np.arange(0, 40, 2), top1_right])
    en[with_fix, 2] = true_p[with_fix] + rng.normal(0, 8.0, (len(with_fix), 2))
    far = rng.choice(np.arange(0, 40, 2), 4, replace=False)
    bearing = rng.uniform(0, 2 * np.pi, 4)
    en[far, 2] = true_p[far] + rng.uniform(50, 500, (4, 1)) * np.stack([np.cos(bearing), np.sin(bearing)], -1)
    sigma[with_fix, 2] = 8.0
    hyps = Hypotheses(en, wrap_deg(hd), sigma, rank)
    errors = {rule: _placement_errors(q, yaw, hyps, AlignConfig(outlier_by_fix=rule, outlier_by_top1=False),
                                      true_p)[1] for rule in (False, True)}  # fmt: skip
    assert errors[False][top1_right].min() >= 30.0
    assert errors[True][top1_right].max() <= 5.0
    assert errors[True][:40].max() <= 5.0 and errors[False][:40].max() <= 5.0


def test_images_go_to_the_part_their_hypotheses_back_most():
    """The glued street: the six glued views whose top-1 is the twin (their second right) stay with the
    submodel, about 40 m off, when the splits alone decide. Three of them have a third hypothesis at the
    truth too (backing 0.8 + 0.64 there against 1.0 at the twin): reassigned by support, they join the
    part split off by the other glued views and land within 5 m, unflagged; the other three and the 40
    stay where they were."""
    rng = np.random.default_rng(4)
    q, yaw, true_p, en, hd, glued, top1_right = _glued_street(rng)
    twin_top1 = glued[1::2]
    backed = twin_top1[:3]
    en[backed, 2] = true_p[backed] + rng.normal(0, 1.0, (3, 2))
    hd[backed, 2] = hd[backed, 1] + rng.normal(0, 2.0, 3)
    hyps = Hypotheses(en, wrap_deg(hd))
    _, off = _placement_errors(q, yaw, hyps, AlignConfig(reassign_by_support=False), true_p)
    parts, on = _placement_errors(q, yaw, hyps, AlignConfig(), true_p)
    assert off[backed].min() >= 30.0 and off[top1_right].max() <= 5.0
    assert on[backed].max() <= 5.0 and on[top1_right].max() <= 5.0 and on[:40].max() <= 5.0
    assert on[twin_top1[3:]].min() >= 30.0
    (joined,) = [p for p in parts if set(backed) <= set(p.images)]
    assert set(top1_right) <= set(joined.images) and not joined.outlier.any()
    assert set(joined.images[joined.reassigned]) == set(backed)
