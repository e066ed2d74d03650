"""Where the aligned parts put their images: ENU camera poses, and the fallback of an image no part
holds (one of its cross-view hypotheses).

Heights: a levelled submodel has no metric height, and satellite poses none at all, so each part's
median camera is put ``CAMERA_HEIGHT_M`` above ENU up = 0 (the ground), a stated prior for handheld
photos, as the cross-view matcher's.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pycolmap

from satsfm.alignment.merge import PlacedPart
from satsfm.consensus.kde import Hypotheses
from satsfm.crossview.hypotheses import FALLBACK_BACKEND, HypothesisSet
from satsfm.sfm.submodel import Submodel

if TYPE_CHECKING:
    from satsfm.alignment.split import AlignedPart

CAMERA_HEIGHT_M = 1.6


@dataclass(frozen=True)
class ImagePose:
    stem: str
    east_m: float
    north_m: float
    up_m: float
    cam_from_enu: np.ndarray
    confidence: float
    status: str
    submodel: int | None
    part: str | None


def hypothesis_arrays(hyps: HypothesisSet, stems: list[str]) -> Hypotheses:
    """The hypotheses of ``stems`` as arrays for the consensus (NaN where an image has fewer), each
    ranked among its own source's (the calibrated ones, an ``ensemble``'s, all one source); a ``fallback``
    hypothesis (a backend's stand-in for an image it could not localise) casts no vote."""
    k = max((len(hyps.images[s].hypotheses) for s in stems if s in hyps.images), default=1)
    en = np.full((len(stems), k, 2), np.nan)
    hd = np.full((len(stems), k), np.nan)
    sigma = np.zeros((len(stems), k))
    rank = np.zeros((len(stems), k), int)
    probability = np.full((len(stems), k), np.nan)
    for i, stem in enumerate(stems):
        im = hyps.images.get(stem)
        seen: Counter[str] = Counter()
        for j, h in enumerate(im.hypotheses if im else ()):
            source = h.backend if h.probability is None else "calibrated"
            rank[i, j] = seen[source]
            seen[source] += 1
            if h.backend == FALLBACK_BACKEND:
                continue
            en[i, j] = (h.east_m, h.north_m)
            hd[i, j] = np.nan if h.heading_deg is None else h.heading_deg
            sigma[i, j] = h.sigma_m
            probability[i, j] = np.nan if h.probability is None else h.probability
    return Hypotheses(en, hd, sigma, rank, probability)


def _enu_from_level(part: AlignedPart, z_level: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(scale, 3x3 rotation, translation) taking levelled coordinates to ENU: the part's 4-DoF
    similarity, and heights put so that the median camera stands ``CAMERA_HEIGHT_M`` above ENU up = 0."""
    sim = part.similarity
    assert sim is not None  # only aligned parts are placed
    rotation = np.eye(3)
    rotation[:2, :2] = sim.rotation  # clockwise by the yaw, about up
    up0 = CAMERA_HEIGHT_M - sim.scale * float(np.median(z_level))
    return sim.scale, rotation, np.array([sim.translation[0], sim.translation[1], up0])


def poses_of_submodel(sub: Submodel, rec: pycolmap.Reconstruction,
                      parts: list[AlignedPart]) -> tuple[list[ImagePose], list[PlacedPart]]:  # fmt: skip
    """Every image of the aligned ``parts`` of one submodel, placed in ENU, and the parts as placed."""
    by_name = {rec.image(i).name: rec.image(i) for i in rec.reg_image_ids()}
    z_level = np.array([im.z for im in sub.images])
    poses, placed = [], []
    for part in parts:
        scale, rotation, translation = _enu_from_level(part, z_level)
        enu_from_model = rotation @ sub.level_from_model
        names = frozenset(sub.images[i].name for i in part.images)
        placed.append(PlacedPart(rec, names, scale, enu_from_model, translation))
        for idx, is_outlier in zip(part.images, part.outlier, strict=True):
            image = sub.images[idx]
            centre, cam_from_enu = placed[-1].place(by_name[image.name])
            status = "aligned-outlier" if is_outlier else "aligned"
            confidence = float(np.clip(part.confidence * (0.3 if is_outlier else 1.0), 0.0, 1.0))
            east, north, up = (float(v) for v in centre)
            poses.append(ImagePose(Path(image.name).stem, east, north, up, cam_from_enu, confidence, status, sub.id,
                                   part.path))  # fmt: skip
    return poses, placed


def fallback_pose(stem: str, hyps: HypothesisSet, reason: str, k: int = 0, share: float = 1.0) -> ImagePose:
    """An image's hypothesis ``k`` (default its top-1) as its pose, with why (and, for a position-only one,
    that its heading is unknown); its confidence half the image's, times ``share`` for another than the
    top-1 (``satsfm.alignment.pick``: its share of the image's backing)."""
    im = hyps.images[stem]
    chosen = im.hypotheses[k]  # every image has one, a fallback at least
    unknown = ", heading unknown" if chosen.heading_deg is None else ""
    confidence = 0.5 * im.confidence * (share if k else 1.0)
    return ImagePose(stem, chosen.east_m, chosen.north_m, CAMERA_HEIGHT_M, im.cam_from_enu(k), confidence,
                     f"crossview-fallback: {reason}{unknown}", None, None)  # fmt: skip
