import pytest

from satsfm.errors import SatsfmError
from satsfm.sfm.pairs import (
    PosePrior,
    exhaustive_pairs,
    pairs_from_poses,
    pairs_from_retrieval,
    read_pairs,
    unique_pairs,
    write_pairs,
)


def test_exhaustive_and_unique_pairs():
    assert exhaustive_pairs(["c", "a", "b"]) == [("a", "b"), ("a", "c"), ("b", "c")]
    assert unique_pairs([("b", "a"), ("a", "b"), ("a", "a")]) == [("a", "b")]
    assert len(exhaustive_pairs([f"{i}.jpg" for i in range(10)])) == 45


def test_retrieval_pairs_are_symmetrised():
    names = ["a", "b", "c", "d"]
    assert pairs_from_retrieval(names, [[1], [0], [3], [1]]) == [("a", "b"), ("b", "d"), ("c", "d")]


def test_pairs_from_poses_keep_near_cameras_facing_alike():
    priors = {
        "a": PosePrior(0.0, 0.0, 10.0),
        "b": PosePrior(5.0, 0.0, 20.0),  # near, similar heading
        "c": PosePrior(3.0, 0.0, 190.0),  # near, facing the other way
        "d": PosePrior(100.0, 0.0, 10.0),  # far
        "e": PosePrior(0.0, 8.0, -170.0 + 360.0 - 5.0),  # heading 185 = -175: similar to c
    }
    pairs = pairs_from_poses(priors, num_neighbors=5, max_distance_m=40.0, max_heading_diff_deg=45.0)
    assert pairs == [("a", "b"), ("c", "e")]
    nearest_only = pairs_from_poses(priors, num_neighbors=1, max_distance_m=40.0, max_heading_diff_deg=180.0)
    assert ("a", "c") in nearest_only and ("a", "d") not in nearest_only


def test_pair_file_round_trip_and_bad_names(tmp_path):
    pairs = [("a.jpg", "b.jpg"), ("a.jpg", "c.jpg")]
    path = write_pairs(tmp_path / "pairs.txt", pairs)
    assert path.read_text() == "a.jpg b.jpg\na.jpg c.jpg\n"
    assert read_pairs(path) == pairs
    with pytest.raises(SatsfmError, match="spaces"):
        write_pairs(tmp_path / "bad.txt", [("a b.jpg", "c.jpg")])
    (tmp_path / "broken.txt").write_text("a.jpg\n")
    with pytest.raises(SatsfmError, match="broken.txt:1"):
        read_pairs(tmp_path / "broken.txt")
