import numpy as np

from satsfm.geo.orientation import rot_z_deg
from satsfm.geo.similarity import fit_similarity


def test_fit_similarity_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(30, 3))
    rotation = rot_z_deg(37.0) @ np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])
    dst = 2.5 * src @ rotation.T + np.array([10.0, -4.0, 1.0])
    sim = fit_similarity(src, dst)
    assert abs(sim.scale - 2.5) < 1e-9
    assert np.allclose(sim.rotation, rotation, atol=1e-9)
    assert np.allclose(sim.apply(src), dst, atol=1e-9)


def test_fit_similarity_in_2d_without_scale_and_never_a_reflection():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(10, 2))
    mirrored = src * np.array([1.0, -1.0])
    sim = fit_similarity(src, mirrored, with_scale=False)
    assert sim.scale == 1.0
    assert np.linalg.det(sim.rotation) > 0
