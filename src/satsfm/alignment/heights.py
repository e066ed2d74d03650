"""How high above the ground a part's similarity puts its cameras: a physical check of its scale.

Ground-level photos are taken from about a hand's height. Each camera's height above the ground, in the
levelled submodel's units, is its height over the low end (``percentile``) of the 3-D points it observes
(those seen by at least ``min_track_length`` images: the ground ahead of it and the feet of what stands
on it); a part's similarity scale turns the median over its cameras into metres. Hypotheses that agree on
a wrong place can agree on a wrong scale too, and a scale that puts the cameras below ``min_m`` or above
``max_m`` is not the scene's: the part is unreliable. Where the submodel's up is not trusted the heights
mean nothing and nothing is checked.

Measurements: docs/experiments.md (2026-12-24, ninth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from satsfm.geo.similarity import Similarity
from satsfm.sfm.submodel import Submodel


@dataclass(frozen=True)
class HeightConfig:
    """The camera-height check of a part's scale (module docstring)."""

    enabled: bool = True
    min_m: float = 0.3
    """A part whose cameras stand lower than this above the ground, in the median, is unreliable ..."""
    max_m: float = 6.0
    """... and one whose cameras stand higher than this, m."""
    percentile: float = 5.0
    """A camera's ground is this percentile of the heights of the points it observes."""
    min_points: int = 20
    """A camera observing fewer points (of ``min_track_length``) has no height."""
    min_track_length: int = 3


def camera_heights_level(sub: Submodel, rec: pycolmap.Reconstruction, conf: HeightConfig) -> np.ndarray:
    """``(N,)`` per image of ``sub`` its height above the ground in levelled model units, NaN where it
    observes fewer than ``min_points`` points."""
    up_level = sub.level_from_model[2]
    by_name = {image.name: image for image in rec.images.values()}
    heights = np.full(len(sub.images), np.nan)
    for i, levelled in enumerate(sub.images):
        image = by_name[levelled.name]
        points = (rec.points3D[p.point3D_id] for p in image.points2D if p.has_point3D())
        z = np.array([point.xyz @ up_level for point in points if point.track.length() >= conf.min_track_length])
        if len(z) >= conf.min_points:
            heights[i] = levelled.z - float(np.percentile(z, conf.percentile))
    return heights


def implausible_height(sim: Similarity, heights_level: np.ndarray | None, conf: HeightConfig) -> str | None:
    """Why ``sim`` cannot be the scene's scale (its cameras' median height above the ground, ``heights_level``
    of the part's images, out of range), or None when it can or nothing is known."""
    if not conf.enabled or heights_level is None or not np.isfinite(heights_level).any():
        return None
    height_m = sim.scale * float(np.nanmedian(heights_level))
    if conf.min_m <= height_m <= conf.max_m:
        return None
    return f"cameras {height_m:.2f} m above the ground at scale {sim.scale:.3g}"
