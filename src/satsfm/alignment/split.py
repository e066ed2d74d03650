"""Alignment of a levelled submodel to ENU with recursive splitting (PIPELINE section 6).

The 4-DoF similarity comes from the KDE consensus (``satsfm.consensus.kde``). An image is an outlier
when none of its hypotheses lies within ``outlier_threshold_m`` (15 m; a hypothesis with a stated
uncertainty ``u``: ``max(15 m, sigma_reach * u)``) of where the similarity puts it with a heading that
agrees (a position-only one agrees with any), or when its position fix (a phone's GPS: a position-only
hypothesis with a stated uncertainty) and its cross-view top-1 both disagree, whatever a lower-rank
hypothesis says (a look-alike's twin, where SfM glued the image). An image whose cross-view top-1
disagrees while a lower-rank hypothesis agrees (the twin again, or a top-1 gone astray on its own) is
split off with them, and goes back to the submodel, unflagged, when its part finds no similarity of its
own or one that none of its other hypotheses agrees with. When at least ``min_outliers_to_split`` (3)
images are split off, the submodel may hold two sub-scenes wrongly glued together (doppelgangers): they
become a new part, keeping their SfM poses, aligned recursively on their hypotheses less those that
agreed with the submodel's similarity (what glued them there).
A part whose own consensus is reliable gets its own similarity when it is at its parent's scale (a piece
of the same reconstruction) or when it is a region of the reconstruction of its own, most of the 3D
points its images observe unseen by the submodel's other images (a piece glued on by look-alikes, or
drifted, at a scale of its own); otherwise its images stay with their parent's similarity, flagged as
outliers (images among the rest, their points seen by it: SfM ties them to it, and their hypotheses
agree on a look-alike), unless the submodel's levelled geometry is not to be carried
(``carry_outliers`` off: its up is not trusted, a bent model), when they get none. A glued submodel
halves the consensus support, so one that is weak overall but coherent on enough images
(``min_part_inliers``, ``min_part_inlier_fraction``) is judged on those alone before splitting. A
consensus whose scale puts the cameras implausibly high or low above the ground
(``satsfm.alignment.heights``) is unreliable. Every split is recorded.

Once the splits are done, each image of a submodel that several similarities place (its own parts') goes
to the one its hypotheses back most (``reassign_by_support``): the splits follow the top-1, and where two
sub-scenes are glued an image's top-1 can be its twin while its other hypotheses say where it stands.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from satsfm.alignment.decide import DecideConfig
from satsfm.alignment.heights import HeightConfig, implausible_height
from satsfm.alignment.pick import PickConfig
from satsfm.alignment.refine import RefineConfig
from satsfm.alignment.register import RegisterConfig
from satsfm.consensus.kde import (
    ConsensusConfig,
    ConsensusResult,
    Hypotheses,
    agreeing_hypotheses,
    consensus,
)
from satsfm.geo.similarity import Similarity


@dataclass(frozen=True)
class AlignConfig:
    """How submodels are aligned, split and judged."""

    outlier_threshold_m: float = 15.0
    """An image none of whose hypotheses lies within this of where the similarity puts it is an outlier."""
    min_outliers_to_split: int = 3
    """A submodel with at least this many outliers is split (module docstring)."""
    min_part_inliers: int = 6
    """A weak submodel coherent on at least this many images ..."""
    min_part_inlier_fraction: float = 0.08
    """... and this fraction of its N (``max`` of the two) is judged on them alone (chance agreement stays
    below it)."""
    max_part_scale_ratio: float = 1.1
    """A split-off part whose own scale differs from its parent's by more than this keeps the parent's ..."""
    max_shared_point_fraction: float = 0.75
    """... unless at most this fraction of the 3D points its images observe are observed by the submodel's
    other images too (a region of its own)."""
    outlier_by_fix: bool = True
    """An image whose position fix (a position-only hypothesis with a stated uncertainty: a phone's GPS)
    and cross-view top-1 both disagree with the similarity is an outlier even where a lower-rank
    hypothesis agrees (a look-alike's: two independent sources against one)."""
    outlier_by_top1: bool = True
    """An image whose cross-view top-1 disagrees with the similarity is split off with the outliers even
    where a lower-rank hypothesis agrees; where its part does not place it by another of its hypotheses,
    it goes back to its parent unflagged."""
    max_depth: int = 4
    """Splits nest at most this deep."""
    reassign_by_support: bool = True
    """Once split, each image goes to the part whose similarity its hypotheses back most, where that backing
    exceeds its own part's (``reassign_by_support``)."""
    consensus: ConsensusConfig = field(default_factory=ConsensusConfig)
    height: HeightConfig = field(default_factory=HeightConfig)
    """A part whose scale puts its cameras implausibly high or low above the ground is unreliable."""
    decide: DecideConfig = field(default_factory=DecideConfig)
    """An unreliable submodel's placements weighed against the reliable parts."""
    refine: RefineConfig = field(default_factory=RefineConfig)
    """The merged model's bundle adjustment with the consensus positions as priors."""
    register: RegisterConfig = field(default_factory=RegisterConfig)
    """Registration of the images no part placed into the merged model by their matches."""
    pick: PickConfig = field(default_factory=PickConfig)
    """How an image nothing placed chooses among its hypotheses."""


@dataclass(frozen=True)
class AlignedPart:
    """Images (indices into the submodel) sharing one similarity, or none when unreliable."""

    path: str
    """Where the part came from: ``"0"`` is the whole submodel, ``"0.1"`` the outliers split off it."""
    images: np.ndarray
    similarity: Similarity | None
    confidence: float
    reason: str
    outlier: np.ndarray  # (len(images),) bool: no hypothesis agrees with the similarity
    inherited: bool = False
    """True when the images stay with the parent's similarity because their own part was unreliable."""
    reassigned: np.ndarray | None = None
    """(len(images),) bool: moved here from another part by ``reassign_by_support``; None: none was."""


def _same_scale(part: Similarity, parent: Similarity, conf: AlignConfig) -> bool:
    """A part split off a submodel is a rigid piece of the same reconstruction: its scale must be the
    parent's, up to ``max_part_scale_ratio``."""
    return abs(np.log(part.scale / parent.scale)) <= np.log(conf.max_part_scale_ratio)


@dataclass(frozen=True)
class Covisibility:
    """Per image (a row of the submodel's arrays) the ids of the 3D points it observes, and the points that
    the submodel's images outside these rows observe."""

    observed: tuple[frozenset[int], ...]
    outside: frozenset[int] = frozenset()

    def rows(self, idx: np.ndarray) -> Covisibility:
        """These rows only, the others' points joining ``outside``."""
        inside = set(idx.tolist())
        rest = (points for i, points in enumerate(self.observed) if i not in inside)
        return Covisibility(tuple(self.observed[i] for i in idx), self.outside.union(*rest))

    def shared_fraction(self, members: np.ndarray) -> float:
        """The fraction of the 3D points that the images ``members`` observe which some other image of the
        submodel observes too; 1.0 when they observe none."""
        inside = set(members.tolist())
        mine = frozenset().union(*(self.observed[i] for i in inside))
        rest = self.outside.union(*(points for i, points in enumerate(self.observed) if i not in inside))
        return len(mine & rest) / len(mine) if mine else 1.0


def _top1_against(hyps: Hypotheses, within: np.ndarray) -> np.ndarray:
    """(N,) the images whose headed top-1 is not ``within`` reach ((N, K))."""
    valid = np.isfinite(hyps.east_north_m).all(axis=-1)
    top1 = valid & ~np.isnan(hyps.heading_deg) & (hyps.ranks == 0)
    return top1.any(axis=1) & ~(within & top1).any(axis=1)


def _against_fix_and_top1(hyps: Hypotheses, within: np.ndarray) -> np.ndarray:
    """(N,) the images that have a position fix and a headed top-1, neither ``within`` reach ((N, K))."""
    fix = np.isfinite(hyps.east_north_m).all(axis=-1) & np.isnan(hyps.heading_deg) & (hyps.sigma > 0)
    return fix.any(axis=1) & ~(within & fix).any(axis=1) & _top1_against(hyps, within)


def align_with_splits(q: np.ndarray, yaw_deg: np.ndarray, hyps: Hypotheses, conf: AlignConfig | None = None,
                      path: str = "0", depth: int = 0, carry_outliers: bool = True,
                      covisibility: Covisibility | None = None,
                      heights_level: np.ndarray | None = None) -> list[AlignedPart]:  # fmt: skip
    """Align a levelled submodel, splitting off outliers recursively (see the module docstring); without
    ``covisibility`` no part is a region of its own; with ``heights_level`` (``(N,)``, each camera's height
    above the ground in levelled units, ``satsfm.alignment.heights``) a part whose scale puts its cameras
    implausibly high or low is unreliable."""
    conf = conf or AlignConfig()
    images = np.arange(len(q))
    result: ConsensusResult = consensus(q, yaw_deg, hyps, conf.consensus)
    if not result.reliable and result.inliers.sum() >= max(conf.min_part_inliers,
                                                           conf.min_part_inlier_fraction * len(q)):  # fmt: skip
        # Weak over the whole submodel but coherent on part of it (two sub-scenes glued together halve
        # the support): the consensus of that part alone decides, and the rest is split off below.
        inliers = np.nonzero(result.inliers)[0]
        result = consensus(q[inliers], yaw_deg[inliers], hyps.rows(inliers), conf.consensus)
    if result.reliable and result.similarity is not None:
        why = implausible_height(result.similarity, heights_level, conf.height)
        result = replace(result, reliable=False, reason=f"unreliable: {why}") if why else result
    if not result.reliable:
        return [AlignedPart(path, images, result.similarity, result.confidence, result.reason,
                            np.ones(len(q), bool))]  # fmt: skip
    sim = result.similarity
    assert sim is not None  # a reliable consensus has one
    within = agreeing_hypotheses(sim, q, yaw_deg, hyps, conf.outlier_threshold_m, conf.consensus)
    outlier = ~np.asarray(within.any(axis=1))
    if conf.outlier_by_fix:
        outlier |= _against_fix_and_top1(hyps, within)
    off_top1 = ~outlier & _top1_against(hyps, within) if conf.outlier_by_top1 else np.zeros(len(q), bool)
    if (outlier | off_top1).sum() < conf.min_outliers_to_split or depth >= conf.max_depth:
        return [AlignedPart(path, images, sim, result.confidence, "ok", outlier)]
    keep = np.nonzero(~outlier & ~off_top1)[0]
    split = np.nonzero(outlier | off_top1)[0]
    parts = [AlignedPart(path, keep, sim, result.confidence, "ok", np.zeros(len(keep), bool))]
    back: list[int] = []
    # what agrees with this similarity glued them here: the split-off part is judged on the rest
    rest = hyps.rows(split).without(within[split])
    for part in align_with_splits(q[split], yaw_deg[split], rest, conf, f"{path}.1", depth + 1, carry_outliers,
                                  covisibility and covisibility.rows(split),
                                  None if heights_level is None else heights_level[split]):  # fmt: skip
        members = split[part.images]
        reason = part.reason
        if part.similarity is not None and reason == "ok" and not _same_scale(part.similarity, sim, conf):
            shared = covisibility.shared_fraction(members) if covisibility else 1.0
            if shared > conf.max_shared_point_fraction:
                reason = (f"scale {part.similarity.scale:.3g} is not the parent's {sim.scale:.3g}, "
                          f"{shared:.0%} of its points seen by the rest")  # fmt: skip
        placed = part.similarity is not None and reason == "ok"
        # an image split off by its top-1 alone, whose hypotheses agree with nothing there, goes back
        back_here = off_top1[members] & (part.outlier if placed else True)
        back.extend(members[back_here].tolist())
        members, flagged = members[~back_here], part.outlier[~back_here]
        if not len(members):
            continue
        if placed:
            parts.append(AlignedPart(part.path, members, part.similarity, part.confidence, "ok", flagged))
            continue
        if carry_outliers:  # not a sub-scene of its own: keep the parent's similarity, flagged
            parts.append(AlignedPart(part.path, members, sim, result.confidence, f"outliers of {path} ({reason})",
                                     np.ones(len(members), bool), inherited=True))  # fmt: skip
        else:
            parts.append(AlignedPart(part.path, members, None, 0.0, f"outliers of {path} ({reason}), not carried",
                                     np.ones(len(members), bool)))  # fmt: skip
    if back:
        keep = np.sort(np.concatenate([keep, back]))
        parts[0] = AlignedPart(path, keep, sim, result.confidence, "ok", np.zeros(len(keep), bool))
    return reassign_by_support(parts, q, yaw_deg, hyps, conf) if depth == 0 and conf.reassign_by_support else parts


def reassign_by_support(parts: list[AlignedPart], q: np.ndarray, yaw_deg: np.ndarray, hyps: Hypotheses,
                        conf: AlignConfig) -> list[AlignedPart]:  # fmt: skip
    """The parts of one submodel (levelled centres ``q`` ``(N, 2)``, yaws ``yaw_deg`` ``(N,)``, hypotheses
    ``hyps`` of its N images), each image that a similarity places moved to the part of its own similarity
    (``reason`` ok) whose placement its hypotheses back most: the summed prior weight
    (``Hypotheses.prior_weight``) of those within the outlier reach with a heading that agrees, where that
    sum exceeds its own similarity's. A moved image is not an outlier; a split-off part left empty is dropped."""
    own = [(k, part.similarity) for k, part in enumerate(parts) if part.similarity is not None and part.reason == "ok"]
    if len(own) < 2:
        return parts
    weight = np.nan_to_num(hyps.prior_weight(conf.consensus.rank_weight_decay))
    support = np.stack([(agreeing_hypotheses(sim, q, yaw_deg, hyps, conf.outlier_threshold_m, conf.consensus)
                         * weight).sum(axis=1) for _, sim in own])  # fmt: skip  # (own parts, N)
    own_index = np.array([k for k, _ in own])
    target = np.full(len(q), -1)  # the part (index into parts) each image moves to, -1: stays
    for part in parts:
        # an inherited part's similarity is its parent's
        mine = next((j for j, (_, sim) in enumerate(own) if sim is part.similarity), None)
        if mine is None:
            continue
        best = support[:, part.images].argmax(axis=0)
        gain = support[best, part.images] > support[mine, part.images] + 1e-9
        target[part.images[gain]] = own_index[best[gain]]
    if not (target >= 0).any():
        return parts
    out = []
    for k, part in enumerate(parts):
        stays = target[part.images] < 0
        moved_in = np.flatnonzero(target == k)
        images = np.concatenate([part.images[stays], moved_in])
        if not len(images) and k:  # the submodel's own part stays, empty or not: its consensus is the record
            continue
        order = np.argsort(images)
        outlier = np.concatenate([part.outlier[stays], np.zeros(len(moved_in), bool)])[order]
        reassigned = np.concatenate([np.zeros(stays.sum(), bool), np.ones(len(moved_in), bool)])[order]
        out.append(replace(part, images=images[order], outlier=outlier,
                           reassigned=reassigned if reassigned.any() else None))  # fmt: skip
    return out
