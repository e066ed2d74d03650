"""Pitch and roll of an image without SfM, from the vertical vanishing point.

Facades, poles and door frames are vertical in the world; in a pinhole image their segments meet at
the vertical vanishing point, which is the world's up direction seen from the camera. Each segment and
the camera centre span a plane with unit normal ``n`` (camera axes, through ``K^-1``); the up direction
``u`` lies in every such plane (``n . u = 0``). RANSAC over pairs of near-vertical segments (their
normals' cross product) finds the direction most of the segments' length agrees with, within
``max_error_deg`` of each plane, and the inliers' length-weighted least squares refines it (the normals'
smallest singular vector).

Segments are taken as straight: the caller removes lens distortion first. Measurements:
docs/experiments.md.
"""

from __future__ import annotations

import cv2
import numpy as np


def estimate_vertical(gray: np.ndarray, K: np.ndarray, rng: np.random.Generator, *, min_length_px: float = 25.0,
                      max_tilt_deg: float = 25.0, max_error_deg: float = 0.5, iterations: int = 300,
                      min_inliers: int = 8) -> np.ndarray | None:  # fmt: skip
    """The world's up, a unit vector in camera axes (x right, y down, z forward), from the image's
    near-vertical segments (module docstring), or None when fewer than ``min_inliers`` segments agree on
    one. Its pitch and roll: ``satsfm.geo.orientation.pitch_roll_from_up``."""
    found = cv2.createLineSegmentDetector().detect(gray)[0]
    if found is None:
        return None
    segments = found.reshape(-1, 4).astype(float)
    delta = segments[:, 2:] - segments[:, :2]
    length = np.hypot(delta[:, 0], delta[:, 1])
    tilt_deg = np.degrees(np.arctan2(np.abs(delta[:, 0]), np.abs(delta[:, 1])))
    keep = (length >= min_length_px) & (tilt_deg <= max_tilt_deg)
    segments, length = segments[keep], length[keep]
    if len(segments) < max(min_inliers, 2):
        return None
    K_inv = np.linalg.inv(K)
    ones = np.ones((len(segments), 1))
    normals = np.cross(np.hstack([segments[:, :2], ones]) @ K_inv.T, np.hstack([segments[:, 2:], ones]) @ K_inv.T)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    max_sin = np.sin(np.radians(max_error_deg))
    best_score, best_inliers = 0.0, None
    for _ in range(iterations):
        i, j = rng.choice(len(normals), 2, replace=False)
        candidate = np.cross(normals[i], normals[j])
        norm = np.linalg.norm(candidate)
        if norm < 1e-9:
            continue
        inliers = np.abs(normals @ (candidate / norm)) <= max_sin
        score = float(length[inliers].sum())
        if score > best_score:
            best_score, best_inliers = score, inliers
    if best_inliers is None or best_inliers.sum() < min_inliers:
        return None
    weighted = normals[best_inliers] * np.sqrt(length[best_inliers])[:, None]
    up = np.linalg.svd(weighted)[2][-1]
    if up[1] > 0:  # camera y points down, so the world's up has a negative y for an upright camera
        up = -up
    return up
