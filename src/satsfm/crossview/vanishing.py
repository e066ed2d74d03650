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


def vertical_segments(gray: np.ndarray, K: np.ndarray, *, min_length_px: float = 25.0,
                      max_tilt_deg: float = 25.0) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The image's segments of ``min_length_px`` or more within ``max_tilt_deg`` of its vertical: the unit
    normals of their planes through the camera centre ``(N, 3)`` (camera axes) and their lengths ``(N,)`` px."""
    found = cv2.createLineSegmentDetector().detect(gray)[0]
    if found is None:
        return np.zeros((0, 3)), np.zeros(0)
    segments = found.reshape(-1, 4).astype(float)
    delta = segments[:, 2:] - segments[:, :2]
    length = np.hypot(delta[:, 0], delta[:, 1])
    tilt_deg = np.degrees(np.arctan2(np.abs(delta[:, 0]), np.abs(delta[:, 1])))
    keep = (length >= min_length_px) & (tilt_deg <= max_tilt_deg)
    segments, length = segments[keep], length[keep]
    K_inv = np.linalg.inv(K)
    ones = np.ones((len(segments), 1))
    normals = np.cross(np.hstack([segments[:, :2], ones]) @ K_inv.T, np.hstack([segments[:, 2:], ones]) @ K_inv.T)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True), length


def vertical_from_segments(normals: np.ndarray, length: np.ndarray, rng: np.random.Generator, *,
                           max_error_deg: float = 0.5, iterations: int = 300,
                           min_inliers: int = 8) -> np.ndarray | None:  # fmt: skip
    """The world's up, a unit vector in camera axes (x right, y down, z forward), that most of the segments'
    length (``vertical_segments``) agrees with within ``max_error_deg``, or None when fewer than
    ``min_inliers`` segments agree on one. Its pitch and roll: ``satsfm.geo.orientation.pitch_roll_from_up``."""
    if len(normals) < max(min_inliers, 2):
        return None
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
