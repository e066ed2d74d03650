"""Global image descriptors for pair selection.

No network weights can be downloaded, so the default descriptor is learned on the collection itself:
VLAD (Jegou et al. 2010) over the images' own SIFT descriptors, with a k-means codebook, intra-
normalisation, signed square root and L2 normalisation (Arandjelovic & Zisserman 2013). A learned
descriptor (NetVLAD, EigenPlaces, ...) plugs in by implementing :class:`GlobalDescriptor`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
from scipy.cluster.vq import kmeans2


class GlobalDescriptor(Protocol):
    """Maps each image's local descriptors to one L2-normalised vector; similar places, similar vectors."""

    def fit(self, local_descriptors: Sequence[np.ndarray], rng: np.random.Generator) -> None: ...

    def encode(self, local_descriptors: np.ndarray) -> np.ndarray: ...


class Vlad:
    """VLAD over float local descriptors ``(N, D)`` with a codebook of ``n_clusters`` words."""

    def __init__(self, n_clusters: int = 64, max_training_descriptors: int = 100_000):
        self.n_clusters = n_clusters
        self.max_training_descriptors = max_training_descriptors
        self.centroids: np.ndarray | None = None

    @staticmethod
    def _normalise(descriptors: np.ndarray) -> np.ndarray:
        d = descriptors.astype(np.float32)
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)

    def fit(self, local_descriptors: Sequence[np.ndarray], rng: np.random.Generator) -> None:
        pool = np.concatenate([d for d in local_descriptors if len(d)], axis=0)
        if len(pool) > self.max_training_descriptors:
            pool = pool[rng.choice(len(pool), self.max_training_descriptors, replace=False)]
        k = min(self.n_clusters, len(pool))
        seed = int(rng.integers(2**31))
        self.centroids, _ = kmeans2(self._normalise(pool).astype(np.float64), k, iter=10, minit="points", seed=seed)

    def encode(self, local_descriptors: np.ndarray) -> np.ndarray:
        assert self.centroids is not None, "fit the codebook first"
        k, dim = self.centroids.shape
        if len(local_descriptors) == 0:
            return np.zeros(k * dim, np.float32)
        d = self._normalise(local_descriptors).astype(np.float64)
        words = _nearest(d, self.centroids)
        residuals = np.zeros((k, dim))
        np.add.at(residuals, words, d - self.centroids[words])
        residuals /= np.maximum(np.linalg.norm(residuals, axis=1, keepdims=True), 1e-12)  # intra-normalisation
        v = residuals.ravel()
        v = np.sign(v) * np.sqrt(np.abs(v))
        return (v / max(float(np.linalg.norm(v)), 1e-12)).astype(np.float32)


def _nearest(points: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """Index of the nearest centroid of each point, by the expanded squared distance (memory light)."""
    d2 = (points**2).sum(1)[:, None] - 2.0 * points @ centroids.T + (centroids**2).sum(1)[None]
    return np.argmin(d2, axis=1)


def query_expansion(descriptors: np.ndarray, n: int) -> np.ndarray:
    """Average query expansion (Chum et al. 2007): each L2-normalised row replaced by the normalised mean of
    itself and its ``n`` most similar rows, so images linked through a common neighbour come closer."""
    if n < 1 or len(descriptors) < 2:
        return descriptors
    sim = descriptors @ descriptors.T
    nearest = np.argsort(-sim, axis=1, kind="stable")[:, : n + 1]  # includes the row itself
    expanded = descriptors[nearest].mean(axis=1)
    return expanded / np.maximum(np.linalg.norm(expanded, axis=1, keepdims=True), 1e-12)


def top_k_similar(descriptors: np.ndarray, k: int) -> list[list[int]]:
    """For each row of ``descriptors`` ``(N, D)``, the indices of its ``k`` most similar other rows, best first."""
    sim = descriptors @ descriptors.T
    np.fill_diagonal(sim, -np.inf)
    k = min(k, len(descriptors) - 1)
    order = np.argsort(-sim, axis=1, kind="stable")[:, :k]
    return [list(map(int, row)) for row in order]
