import numpy as np

from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll
from satsfm.sfm.colmap import VerifiedPair, relative_yaw_deg
from satsfm.sfm.config import SfmConfig
from satsfm.sfm.doppelganger import prune_by_priors, vote_priors
from satsfm.sfm.pairs import PosePrior
from satsfm.sfm.pipeline import prune_pairs

LIMITS = {"max_distance_m": 80.0, "max_yaw_diff_deg": 45.0, "max_duplicate_distance_m": 30.0}


def _pair(a, b, yaw, config="CALIBRATED"):
    return VerifiedPair((a, b), np.zeros((40, 2), int), config, yaw)


def test_relative_yaw_of_upright_cameras():
    for h0, h1 in [(10.0, 35.0), (170.0, -160.0), (0.0, -90.0)]:
        r0 = cam_from_enu_from_heading_pitch_roll(h0, -6.0, 1.0)
        r1 = cam_from_enu_from_heading_pitch_roll(h1, -4.0, -1.0)
        expected = (h1 - h0 + 180.0) % 360.0 - 180.0
        assert abs(relative_yaw_deg(r1 @ r0.T) - expected) < 1.0


def test_prune_by_priors_cuts_far_and_turned_pairs():
    priors = {
        "s1": PosePrior(0.0, -10.0, 45.0),
        "s2": PosePrior(4.0, -10.0, 50.0),
        "n1": PosePrior(0.0, 10.0, -135.0),  # the look-alike facade on the other side, facing back
        "far": PosePrior(0.0, 200.0, 45.0),
        "copy": PosePrior(0.0, 30.0, 45.0),  # a near-duplicate view of s1's, 40 m off
        "burst": PosePrior(1.0, -10.0, 45.0),  # and one taken a metre from it
    }
    pairs = [
        _pair("s1.jpg", "s2.jpg", 4.0),  # true neighbours: relative yaw agrees with the priors' 5 deg
        _pair("n1.jpg", "s1.jpg", -3.0),  # doppelganger: matched as if facing alike, priors say 180 deg
        _pair("far.jpg", "s1.jpg", 1.0),
        _pair("s2.jpg", "nobody.jpg", 0.0),  # no prior: kept
        _pair("copy.jpg", "s1.jpg", None, "WATERMARK"),  # no relative pose: only the distance can judge it
        _pair("burst.jpg", "s1.jpg", None, "WATERMARK"),
    ]
    pruned = prune_by_priors(pairs, priors, **LIMITS)
    by_pair = {p.names: p for p in pruned}
    assert set(by_pair) == {("n1.jpg", "s1.jpg"), ("far.jpg", "s1.jpg"), ("copy.jpg", "s1.jpg")}
    assert by_pair[("copy.jpg", "s1.jpg")].detail == {"distance_m": 40.0, "max_distance_m": 30.0}
    assert by_pair[("n1.jpg", "s1.jpg")].reason == "geo-heading"
    assert abs(by_pair[("n1.jpg", "s1.jpg")].detail["prior_yaw_deg"]) == 180.0
    assert by_pair[("far.jpg", "s1.jpg")].reason == "geo-distance"
    assert by_pair[("far.jpg", "s1.jpg")].detail["distance_m"] == 210.0


def _walk_with_a_twin_placed_image():
    """Seven views walking east along a facade (heading 0, 3 m apart) and three of its look-alike 50 m
    north (heading 180); view w3's prior puts it on the look-alike (as a matcher fooled by the twin
    would). Look-alike pairs verify as if seen from one side (relative yaw 0)."""
    priors = {f"w{k}": PosePrior(3.0 * k, 0.0, 2.0 * k) for k in range(7)}
    priors |= {f"t{k}": PosePrior(3.0 * k, 50.0, 180.0 + 2.0 * k) for k in range(2, 5)}
    priors["w3"] = PosePrior(9.5, 49.0, -174.0)
    pairs = [_pair(f"w{j}.jpg", f"w{k}.jpg", 2.0 * (k - j)) for j in range(7) for k in range(j + 1, 7)]
    pairs += [_pair(f"t{j}.jpg", f"t{k}.jpg", 2.0 * (k - j)) for j in range(2, 5) for k in range(j + 1, 5)]
    pairs += [_pair(f"t{k}.jpg", "w3.jpg", 2.0 * (3 - k)) for k in range(2, 5)]
    return priors, pairs


def test_a_prior_on_the_twin_is_outvoted_by_its_neighbours():
    priors, pairs = _walk_with_a_twin_placed_image()
    voted = vote_priors(pairs, priors, radius_m=30.0, max_yaw_diff_deg=45.0)
    assert {s for s in priors if voted[s] != priors[s]} == {"w3"}  # six walk neighbours against 2 + 3 votes
    assert abs(voted["w3"].east_m - 9.0) < 1e-9 and voted["w3"].north_m == 0.0  # their median
    assert abs(voted["w3"].heading_deg - 6.0) < 1e-9  # each neighbour's heading plus its relative yaw
    pruned = {p.names for p in prune_by_priors(pairs, voted, **LIMITS)}
    assert pruned == {(f"t{k}.jpg", "w3.jpg") for k in range(2, 5)}  # w3 keeps its walk, loses the twin
    unvoted = {p.names for p in prune_by_priors(pairs, priors, **LIMITS)}
    assert unvoted == {tuple(sorted((f"w{k}.jpg", "w3.jpg"))) for k in (0, 1, 2, 4, 5, 6)}


def test_a_prior_no_neighbour_backs_is_not_judged():
    priors = {"a": PosePrior(0.0, 0.0, 0.0), "b": PosePrior(0.0, 60.0, 180.0), "c": PosePrior(0.0, 61.0, 178.0)}
    voted = vote_priors([_pair("a.jpg", "b.jpg", 0.0)], priors, radius_m=30.0, max_yaw_diff_deg=45.0)
    assert voted == {}  # a's own two votes against b's one: neither is placed, so their pair stays
    pairs = [_pair("a.jpg", "b.jpg", 0.0), _pair("b.jpg", "c.jpg", -2.0)]
    voted = vote_priors(pairs, priors, radius_m=30.0, max_yaw_diff_deg=45.0)
    assert voted == {"b": priors["b"], "c": priors["c"]}  # b and c back each other
    assert [p.names for p in prune_by_priors(pairs, voted, **LIMITS)] == []


def test_prune_pairs_records_nothing_without_priors_or_with_pruning_off():
    priors, pairs = _walk_with_a_twin_placed_image()
    assert prune_pairs(pairs, SfmConfig(), {}) == ({}, [])
    assert prune_pairs(pairs, SfmConfig(doppelganger="none"), priors) == (priors, [])
    voted, pruned = prune_pairs(pairs, SfmConfig(), priors)
    assert voted["w3"] != priors["w3"] and len(pruned) == 3
