import numpy as np

from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll
from satsfm.sfm.colmap import VerifiedPair, relative_yaw_deg
from satsfm.sfm.config import SfmConfig
from satsfm.sfm.doppelganger import prune_by_priors
from satsfm.sfm.pairs import PosePrior
from satsfm.sfm.pipeline import prune_pairs


def _pair(a, b, yaw):
    return VerifiedPair((a, b), np.zeros((40, 2), int), "CALIBRATED", yaw)


def test_relative_yaw_of_upright_cameras():
    for h0, h1 in [(10.0, 35.0), (170.0, -160.0), (0.0, -90.0)]:
        r0 = cam_from_enu_from_heading_pitch_roll(h0, -6.0, 1.0)
        r1 = cam_from_enu_from_heading_pitch_roll(h1, -4.0, -1.0)
        expected = (h1 - h0 + 180.0) % 360.0 - 180.0
        assert abs(relative_yaw_deg(r1 @ r0.T) - expected) < 1.0


def test_prune_by_priors_cuts_far_and_turned_pairs_of_confident_images():
    priors = {
        "s1": PosePrior(0.0, -10.0, 45.0),
        "s2": PosePrior(4.0, -10.0, 50.0),
        "n1": PosePrior(0.0, 10.0, -135.0),  # the look-alike facade on the other side, facing back
        "far": PosePrior(0.0, 200.0, 45.0),
        "unsure": PosePrior(0.0, 10.0, -135.0, confidence=0.1),
    }
    pairs = [
        _pair("s1.jpg", "s2.jpg", 4.0),  # true neighbours: relative yaw agrees with the priors' 5 deg
        _pair("n1.jpg", "s1.jpg", -3.0),  # doppelganger: matched as if facing alike, priors say 180 deg
        _pair("far.jpg", "s1.jpg", 1.0),
        _pair("s1.jpg", "unsure.jpg", -3.0),  # not confident: kept
        _pair("s2.jpg", "nobody.jpg", 0.0),  # no prior: kept
    ]
    pruned = prune_by_priors(pairs, priors, max_distance_m=80.0, max_yaw_diff_deg=45.0, min_confidence=0.5)
    by_pair = {p.names: p for p in pruned}
    assert set(by_pair) == {("n1.jpg", "s1.jpg"), ("far.jpg", "s1.jpg")}
    assert by_pair[("n1.jpg", "s1.jpg")].reason == "geo-heading"
    assert abs(by_pair[("n1.jpg", "s1.jpg")].detail["prior_yaw_deg"]) == 180.0
    assert by_pair[("far.jpg", "s1.jpg")].reason == "geo-distance"
    assert by_pair[("far.jpg", "s1.jpg")].detail["distance_m"] == 210.0


def test_priors_too_unsure_to_prune_anything_are_reported(caplog):
    priors = {"a": PosePrior(0.0, 0.0, 0.0, confidence=0.21), "b": PosePrior(0.0, 300.0, 0.0, confidence=0.6)}
    pairs = [_pair("a.jpg", "b.jpg", 0.0)]  # 300 m apart: cut, were both confident
    assert prune_pairs(pairs, SfmConfig(), priors) == []
    assert "1 of 2 pose priors reach geo_prune_min_confidence 0.5 (the highest 0.60)" in caplog.text
    caplog.clear()
    priors["a"] = PosePrior(0.0, 0.0, 0.0, confidence=0.5)
    assert [p.reason for p in prune_pairs(pairs, SfmConfig(), priors)] == ["geo-distance"]
    assert "pose priors reach" not in caplog.text
