import numpy as np

from satsfm.sfm.retrieval import Vlad, top_k_similar


def _place_descriptors(rng, centres, n=300):
    """SIFT-like descriptors of one place: a mix of that place's local patterns plus noise."""
    picks = centres[rng.integers(0, len(centres), n)]
    return np.abs(picks + rng.normal(0, 0.15, picks.shape)).astype(np.float32)


def test_vlad_retrieves_images_of_the_same_place():
    rng = np.random.default_rng(0)
    places = [np.abs(rng.normal(0, 1, (12, 128))) for _ in range(4)]
    images = [_place_descriptors(rng, places[k % 4]) for k in range(16)]  # image k shows place k % 4
    vlad = Vlad(n_clusters=16)
    vlad.fit(images, np.random.default_rng(1))
    desc = np.stack([vlad.encode(d) for d in images])
    assert np.allclose(np.linalg.norm(desc, axis=1), 1.0, atol=1e-5)
    neighbours = top_k_similar(desc, 3)
    hits = [sum(j % 4 == i % 4 for j in row) for i, row in enumerate(neighbours)]
    assert sum(hits) == 16 * 3  # every image's 3 nearest show its own place


def test_vlad_is_deterministic_for_a_seed_and_handles_empty_images():
    rng = np.random.default_rng(3)
    images = [np.abs(rng.normal(size=(200, 128))).astype(np.float32) for _ in range(3)]
    a, b = Vlad(8), Vlad(8)
    a.fit(images, np.random.default_rng(5))
    b.fit(images, np.random.default_rng(5))
    assert np.array_equal(a.encode(images[0]), b.encode(images[0]))
    assert not a.encode(np.zeros((0, 128), np.float32)).any()


def test_top_k_never_returns_self():
    desc = np.eye(4, dtype=np.float32)
    assert all(i not in row for i, row in enumerate(top_k_similar(desc, 10)))
    assert all(len(row) == 3 for row in top_k_similar(desc, 10))
