"""An unreliable submodel's competing placements weighed against the reliable parts of the site.

A submodel the consensus could not trust may still have a few placements its hypotheses back: the
consensus's, then the consensus again on the hypotheses less those the last placement agreed with, up
to ``placements`` of them, each with at least ``min_inliers`` images agreeing. Two models cannot both own
the same ground with views that contradict each other: a placement that puts at least
``min_contradicted`` of its agreeing cameras within ``near_m`` of reliably placed cameras, facing the
same way within ``max_turn_deg``, where the image shares a verified pair with none of them, is
contradicted (they would see the same scene, and their images do not match). When the best-backed
placement is contradicted and exactly one other is not, the submodel takes that one: its agreeing images
are placed by it, with the placement's own (low) consensus confidence, and the record says which
placement decided and why. When nothing decides, the flag stays: its images keep their fallbacks. A
placement whose scale puts the cameras at an implausible height (``satsfm.alignment.heights``) is none.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass, replace

import numpy as np

from satsfm.alignment.heights import HeightConfig, implausible_height
from satsfm.consensus.kde import ConsensusConfig, Hypotheses, agreeing_hypotheses, consensus
from satsfm.geo.angles import angle_diff_deg
from satsfm.geo.similarity import Similarity


@dataclass(frozen=True)
class DecideConfig:
    """How an unreliable submodel's placements are weighed (module docstring)."""

    enabled: bool = True
    placements: int = 3
    """At most this many placements are weighed."""
    near_m: float = 8.0
    """A placed camera this close to reliable ones ..."""
    max_turn_deg: float = 30.0
    """... facing their way within this, with a verified pair with none of them, is contradicted."""
    min_contradicted: int = 2
    """A placement with at least this many contradicted cameras is contradicted."""


@dataclass(frozen=True)
class PlacedCamera:
    """A camera a reliable part placed: its image's stem, ENU east and north (m) and heading (deg)."""

    stem: str
    east_m: float
    north_m: float
    heading_deg: float


@dataclass(frozen=True)
class Placement:
    """One placement of an unreliable submodel."""

    similarity: Similarity
    agreeing: np.ndarray  # (N,) bool: the images whose hypotheses agree with it
    confidence: float
    """Its consensus's confidence."""
    contradicted: int = 0
    """How many of its agreeing cameras the reliable parts contradict."""


@dataclass(frozen=True)
class Weighed:
    """An unreliable submodel's placements, weighed, and the one it takes (None: nothing decided)."""

    placements: list[Placement]
    decided: int | None
    reason: str

    def record(self) -> dict:
        """What ``OUT/aligned/alignment.json`` keeps of it."""
        return {"decided": self.decided, "reason": self.reason,
                "placements": [{"confidence": p.confidence, "agreeing": int(p.agreeing.sum()),
                                "contradicted": p.contradicted, "scale": p.similarity.scale,
                                "yaw_deg": p.similarity.yaw_deg,
                                "translation_m": p.similarity.translation.tolist()}
                               for p in self.placements]}  # fmt: skip


@dataclass(frozen=True)
class Weighing:
    """What a placement is weighed with: the agreement threshold, the consensus's and the height check's
    settings, and the submodel's camera heights (``satsfm.alignment.heights``; None: unknown)."""

    threshold_m: float
    consensus: ConsensusConfig
    height: HeightConfig
    heights_level: np.ndarray | None = None


def _placements(q: np.ndarray, yaw_deg: np.ndarray, hyps: Hypotheses, conf: DecideConfig,
                weighing: Weighing) -> list[Placement]:  # fmt: skip
    """Up to ``conf.placements``, each from the hypotheses the ones before did not agree with; one whose
    scale puts the cameras at an implausible height is none."""
    out: list[Placement] = []
    rest = hyps
    for _ in range(conf.placements):
        result = consensus(q, yaw_deg, rest, weighing.consensus)
        if result.similarity is None:
            break
        within = agreeing_hypotheses(result.similarity, q, yaw_deg, rest, weighing.threshold_m, weighing.consensus)
        agreeing = np.asarray(within.any(axis=1))
        if agreeing.sum() < weighing.consensus.min_inliers:
            break
        if implausible_height(result.similarity, weighing.heights_level, weighing.height) is None:
            out.append(Placement(result.similarity, agreeing, result.confidence))
        rest = rest.without(within)
    return out


def contradicted_cameras(stems: Sequence[str], east_north_m: np.ndarray, heading_deg: np.ndarray,
                         placed: Sequence[PlacedCamera], verified: Collection[frozenset[str]],
                         conf: DecideConfig) -> list[str]:  # fmt: skip
    """The ``stems`` (placed at ``east_north_m`` ``(N, 2)`` with ``heading_deg`` ``(N,)``) that stand near
    reliably placed cameras facing their way and share a verified pair (``frozenset`` of two stems) with
    none of them."""
    if not placed:
        return []
    others = np.array([(c.east_m, c.north_m) for c in placed])
    others_heading = np.array([c.heading_deg for c in placed])
    out = []
    for stem, en, heading in zip(stems, east_north_m, heading_deg, strict=True):
        near = np.linalg.norm(others - en, axis=1) <= conf.near_m
        near &= np.abs(angle_diff_deg(others_heading, heading)) <= conf.max_turn_deg
        mates = [placed[int(j)].stem for j in np.flatnonzero(near)]
        if mates and not any(frozenset((stem, mate)) in verified for mate in mates):
            out.append(stem)
    return out


def weigh_placements(q: np.ndarray, yaw_deg: np.ndarray, hyps: Hypotheses, stems: Sequence[str],
                     placed: Sequence[PlacedCamera], verified: Collection[frozenset[str]], conf: DecideConfig,
                     weighing: Weighing) -> Weighed:  # fmt: skip
    """An unreliable submodel's placements (levelled centres ``q`` ``(N, 2)``, yaws ``(N,)``, its images'
    ``hyps`` and ``stems``) weighed against the reliably placed cameras, and the one it takes (module
    docstring)."""
    placements = []
    for p in _placements(q, yaw_deg, hyps, conf, weighing):
        idx = np.flatnonzero(p.agreeing)
        against = contradicted_cameras([stems[int(i)] for i in idx], p.similarity.apply(q[idx]),
                                       p.similarity.heading_deg(yaw_deg[idx]), placed, verified, conf)  # fmt: skip
        placements.append(replace(p, contradicted=len(against)))
    free = [k for k, p in enumerate(placements) if p.contradicted < conf.min_contradicted]
    if not placements:
        least = weighing.consensus.min_inliers
        return Weighed(placements, None, f"no placement that {least} or more images agree with at a plausible height")
    if 0 in free:
        return Weighed(placements, None, "its best-backed placement is not contradicted")
    if len(free) != 1:
        return Weighed(placements, None, f"{len(free)} placements are not contradicted")
    k = free[0]
    reason = (f"placement {k + 1} of {len(placements)} ({int(placements[k].agreeing.sum())} images agree); "
              f"placement 1 put {placements[0].contradicted} cameras on reliably placed ones they share no "
              "verified pair with")  # fmt: skip
    return Weighed(placements, k, reason)
