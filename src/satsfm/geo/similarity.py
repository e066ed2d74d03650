"""Similarity transforms between point sets: least squares (Umeyama 1991) and robust (pycolmap's LO-RANSAC)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Similarity:
    """``dst = scale * rotation @ src + translation`` in any dimension."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.scale * points @ self.rotation.T + self.translation


def fit_similarity(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = True) -> Similarity:
    """The similarity minimising ``sum ||dst - T(src)||^2`` over points ``(N, D)``, N >= D (proper rotation)."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    cov = b.T @ a / len(src)
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(len(sig))
    d[-1] = np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0
    rotation = u @ np.diag(d) @ vt
    var_s = (a**2).sum() / len(src)
    scale = float((sig * d).sum() / var_s) if with_scale and var_s > 0 else 1.0
    return Similarity(scale, rotation, mu_d - scale * rotation @ mu_s)


def robust_sim3d(src_xyz: np.ndarray, dst_xyz: np.ndarray, max_error: float, seed: int = 0) -> Similarity | None:
    """pycolmap's LO-RANSAC similarity ``dst = s R src + t`` between 3-D point sets ``(N, 3)``, inliers
    within ``max_error`` (in ``dst`` units), seeded; None when it finds none."""
    import pycolmap  # here, not at the top: the least-squares fit's users (consensus) stay numpy-only

    options = pycolmap.RANSACOptions()
    options.max_error = max_error
    options.random_seed = seed
    result = pycolmap.estimate_sim3d_robust(np.asarray(src_xyz, float), np.asarray(dst_xyz, float), options)
    if result is None:
        return None
    tgt_from_src = result["tgt_from_src"]
    return Similarity(float(tgt_from_src.scale), tgt_from_src.rotation.matrix(), np.asarray(tgt_from_src.translation))
