"""How high above the ground a part's similarity puts its cameras: a physical check of its scale.

Ground-level photos are taken from about a hand's height. Each camera's height above the ground, in the
levelled submodel's units, is its height over the low end (``percentile``) of the 3-D points it observes
(those seen by at least ``min_track_length`` images: the ground ahead of it and the feet of what stands
on it); a part's similarity scale turns the median over its cameras into metres. Hypotheses that agree on
a wrong place can agree on a wrong scale too, and a scale that puts the cameras below ``min_m`` or above
``max_m`` is not the scene's: the part is unreliable. Where the submodel's up is not trusted the heights
mean nothing and nothing is checked.

The matcher's ground-plane views need the height in metres, and closer (``measured_heights_m``): once a
part is aligned, each camera's height over the ground under it, the low edge of the 3-D points around it
(the ground, and the feet of what stands on it: the quantiles of the points' heights rise about linearly
from it), at the part's scale.

Measurements: docs/experiments.md (2026-12-24, ninth and tenth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from satsfm.geo.similarity import Similarity
from satsfm.sfm.submodel import Submodel


@dataclass(frozen=True)
class HeightConfig:
    """The camera-height check of a part's scale and the cameras' measured heights (module docstring)."""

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
    ground_radius_m: float = 30.0
    """A camera's measured height (``measured_heights_m``) is over the points within this of it, m ..."""
    ground_percentile: float = 1.0
    """... their ground the low edge of their heights, extrapolated from this percentile and twice it ..."""
    min_ground_points: int = 200
    """... when there are at least this many ..."""
    measured_min_m: float = 1.0
    """... and it stands this high or more ..."""
    measured_max_m: float = 2.2
    """... and this high or less, m: where photos are held by hand (a height outside is taken for a
    ground the points do not reach, and the matcher keeps its prior)."""


@dataclass(frozen=True)
class LevelledPoints:
    """A submodel's 3-D points seen by ``min_track_length`` images or more (``levelled_points``)."""

    ids: np.ndarray
    """(M,) their point3D ids in the reconstruction, ascending."""
    xyz: np.ndarray
    """(M, 3) their levelled positions, model units."""


def levelled_points(sub: Submodel, rec: pycolmap.Reconstruction, conf: HeightConfig) -> LevelledPoints:
    """``rec``'s points seen by ``min_track_length`` images or more, levelled by ``sub``."""
    ids = np.array(sorted(i for i, p in rec.points3D.items() if p.track.length() >= conf.min_track_length), int)
    xyz = np.array([rec.points3D[int(i)].xyz for i in ids]).reshape(-1, 3)
    return LevelledPoints(ids, xyz @ np.asarray(sub.level_from_model).T)


def camera_heights_level(sub: Submodel, rec: pycolmap.Reconstruction, points: LevelledPoints,
                         conf: HeightConfig) -> np.ndarray:  # fmt: skip
    """``(N,)`` per image of ``sub`` its height above the ground in levelled model units, over the
    ``percentile`` of the ``points`` it observes; NaN where it observes fewer than ``min_points``."""
    by_name = {image.name: image for image in rec.images.values()}
    heights = np.full(len(sub.images), np.nan)
    for i, levelled in enumerate(sub.images):
        seen = np.array([p.point3D_id for p in by_name[levelled.name].points2D if p.has_point3D()], int)
        at = np.clip(np.searchsorted(points.ids, seen), 0, max(len(points.ids) - 1, 0))
        z = points.xyz[at[points.ids[at] == seen], 2] if len(points.ids) else np.zeros(0)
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


def measured_heights_m(xy_level: np.ndarray, z_level: np.ndarray, points: np.ndarray, scale: float,
                       conf: HeightConfig) -> np.ndarray:  # fmt: skip
    """``(N,)`` each camera's height above the ground, m, where a similarity of ``scale`` (m per model unit)
    places it: cameras at levelled ``xy_level`` ``(N, 2)`` and ``z_level`` ``(N,)``, over the ground around
    each, the low edge of the heights of the ``points`` ``(M, 3)`` (``LevelledPoints.xyz``) within
    ``ground_radius_m`` horizontally, ``2 P(q) - P(2q)`` of their percentiles at ``q = ground_percentile``;
    NaN with fewer than ``min_ground_points`` there, or outside ``measured_min_m``..``measured_max_m``
    (where no point near the ground was triangulated, the low edge is not the ground)."""
    heights = np.full(len(z_level), np.nan)
    for i, (xy, z) in enumerate(zip(np.asarray(xy_level, float), np.asarray(z_level, float), strict=True)):
        near = scale * np.hypot(*(points[:, :2] - xy).T) <= conf.ground_radius_m
        if near.sum() < conf.min_ground_points:
            continue
        low, higher = np.percentile(points[near, 2], [conf.ground_percentile, 2 * conf.ground_percentile])
        height_m = scale * (z - (2 * low - higher))
        if conf.measured_min_m <= height_m <= conf.measured_max_m:
            heights[i] = height_m
    return heights
