"""Similarity transforms between point sets: least squares (Umeyama 1991) and robust (pycolmap's LO-RANSAC)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from satsfm.geo.angles import wrap_deg
from satsfm.geo.orientation import rot_z_deg


@dataclass(frozen=True)
class Similarity:
    """``dst = scale * rotation @ src + translation`` in any dimension (``b_from_a`` names which frames).

    In 2-D, between a levelled model's plane and east/north, the rotation is a turn about the vertical:
    ``from_yaw`` builds it from ``yaw_deg``, the clockwise turn (as headings turn: a direction at heading
    ``h`` in ``src`` is at ``h + yaw_deg`` in ``dst``), with ``geo.orientation.rot_z_deg`` (counter-
    clockwise) at ``-yaw_deg``."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    @classmethod
    def from_yaw(cls, scale: float, yaw_deg: float, translation: np.ndarray) -> Similarity:
        """A 2-D similarity turning clockwise by ``yaw_deg``."""
        return cls(float(scale), rot_z_deg(-yaw_deg)[:2, :2], np.asarray(translation, float))

    @property
    def yaw_deg(self) -> float:
        """The clockwise turn about the vertical (of a 2-D rotation, or the z part of a 3-D one)."""
        return float(np.degrees(np.arctan2(self.rotation[0, 1], self.rotation[0, 0])))

    def apply(self, points: np.ndarray | list[float]) -> np.ndarray:
        return np.asarray(self.scale * np.asarray(points) @ self.rotation.T + self.translation)

    def heading_deg(self, heading_src_deg: ArrayLike) -> Any:
        """Headings (clockwise) of ``src`` directions in ``dst``, wrapped to [-180, 180)."""
        return wrap_deg(np.asarray(heading_src_deg) + self.yaw_deg)

    def inverse(self) -> Similarity:
        rotation = self.rotation.T
        return Similarity(1.0 / self.scale, rotation, -rotation @ self.translation / self.scale)

    def __matmul__(self, other: Similarity) -> Similarity:
        """``self @ other``: ``other`` first (``c_from_a = c_from_b @ b_from_a``)."""
        return Similarity(self.scale * other.scale, self.rotation @ other.rotation,
                          self.scale * self.rotation @ other.translation + self.translation)  # fmt: skip


def fit_similarity(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = True,
                   weights: np.ndarray | None = None) -> Similarity:  # fmt: skip
    """The similarity minimising ``sum w ||dst - T(src)||^2`` over points ``(N, D)``, N >= D (proper
    rotation); ``weights`` ``(N,)`` > 0, all 1 when not given."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    a, b = src - mu_s, dst - mu_d
    cov = (b * w[:, None]).T @ a
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(len(sig))
    d[-1] = np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0
    rotation = u @ np.diag(d) @ vt
    var_s = float(w @ (a**2).sum(axis=1))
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
    tgt_from_src = result["tgt_from_src"]  # type: ignore[index]  # a dict in pycolmap 4.2, typed as Sim3d
    return Similarity(float(tgt_from_src.scale), tgt_from_src.rotation.matrix(), np.asarray(tgt_from_src.translation))
