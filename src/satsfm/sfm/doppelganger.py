"""Pruning image-graph edges between look-alike images of different places (doppelgangers).

Given pose priors (the cross-view stage's top-1 hypotheses), in two steps:

1. ``vote_priors``: each image's prior is checked against what its verified neighbours' priors say of
   it. A neighbour ``n`` implies the image stands near ``n`` with ``n``'s heading plus the pair's
   verified relative yaw; the implication (the image's own prior counted twice among them) backed by
   the most others, within ``radius_m`` and ``max_yaw_diff_deg``, wins, and where the own prior is not
   among its backers the image takes their median position and mean heading; with fewer than three
   votes for any, the image is not judged. A cross-view stage is wrong for a third of the images or
   more, and a look-alike placed on its twin by the matcher is a coherent error no confidence flags;
   its neighbours outvote both.
2. ``prune_by_priors``: an edge is cut when its two voted poses say

   - ``geo-distance``: they are farther apart than two cameras could see the same thing, or
   - ``geo-heading``: the heading change of the pair's verified relative rotation disagrees with theirs.
     Identical facades on different buildings (turned to face another way) match as if seen from the
     same side: their relative yaw is near 0 where the poses say about 180 deg.

Every cut is recorded with its reason and numbers. Measurements: docs/experiments.md.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from satsfm.geo.angles import angle_diff_deg, mean_angle_deg
from satsfm.sfm.colmap import VerifiedPair
from satsfm.sfm.pairs import Pair, PosePrior

SELF_VOTES = 2
"""Votes of an image's own prior; one that no neighbour backs (and that three votes do not place
elsewhere) keeps its pairs."""


@dataclass(frozen=True)
class PrunedPair:
    names: Pair
    reason: str
    detail: dict

    def to_dict(self) -> dict:
        return asdict(self)


def vote_priors(
    pairs: Iterable[VerifiedPair], priors: Mapping[str, PosePrior], *, radius_m: float, max_yaw_diff_deg: float
) -> dict[str, PosePrior]:
    """Each prior checked by its verified neighbours' (step 1 of the module docstring), keyed by stem;
    an image is left out when no neighbour backs its prior and no implication gathers three votes."""
    implied: dict[str, list[tuple[str, float]]] = {}  # stem -> (neighbour, heading of stem minus the neighbour's)
    for pair in pairs:
        a, b = (Path(n).stem for n in pair.names)
        if a in priors and b in priors and pair.relative_yaw_deg is not None:
            implied.setdefault(a, []).append((b, -pair.relative_yaw_deg))
            implied.setdefault(b, []).append((a, pair.relative_yaw_deg))
    voted = {}
    for stem, prior in priors.items():
        others = implied.get(stem, [])
        xy = np.array([[prior.east_m, prior.north_m]] + [[priors[n].east_m, priors[n].north_m] for n, _ in others])
        heading = np.array([prior.heading_deg] + [priors[n].heading_deg + dy for n, dy in others])
        agree = (np.linalg.norm(xy[:, None] - xy[None], axis=2) <= radius_m) & (
            np.abs(angle_diff_deg(heading[:, None], heading[None])) <= max_yaw_diff_deg
        )
        votes = agree.sum(axis=1) + (SELF_VOTES - 1) * agree[:, 0]
        if votes.max() < SELF_VOTES + 1:
            continue  # no neighbour backs it, nor do any two agree otherwise: not judged
        if votes[0] == votes.max():
            voted[stem] = prior
            continue
        backers = agree[int(np.argmax(votes))]
        east, north = np.median(xy[backers], axis=0)
        voted[stem] = PosePrior(float(east), float(north), mean_angle_deg(heading[backers]))
    return voted


def prune_by_priors(
    pairs: Iterable[VerifiedPair],
    priors: Mapping[str, PosePrior],
    *,
    max_distance_m: float,
    max_yaw_diff_deg: float,
    max_duplicate_distance_m: float,
) -> list[PrunedPair]:
    """The verified pairs to cut (step 2 of the module docstring) by priors keyed by image stem, voted
    ones as a rule; pairs with an image without one are kept. Pairs COLMAP verified as WATERMARK (an
    image shift explains the matches: near-duplicate views, without a relative pose) must stand within
    ``max_duplicate_distance_m``."""
    pruned = []
    for pair in pairs:
        a, b = pair.names
        pa, pb = priors.get(Path(a).stem), priors.get(Path(b).stem)
        if pa is None or pb is None:
            continue
        distance = float(np.hypot(pa.east_m - pb.east_m, pa.north_m - pb.north_m))
        limit_m = max_duplicate_distance_m if pair.config == "WATERMARK" else max_distance_m
        if distance > limit_m:
            pruned.append(PrunedPair(pair.names, "geo-distance",
                                     {"distance_m": round(distance, 2), "max_distance_m": limit_m}))  # fmt: skip
            continue
        if pair.relative_yaw_deg is None:
            continue
        prior_yaw = float(angle_diff_deg(pb.heading_deg, pa.heading_deg))
        disagreement = abs(float(angle_diff_deg(pair.relative_yaw_deg, prior_yaw)))
        if disagreement > max_yaw_diff_deg:
            pruned.append(PrunedPair(pair.names, "geo-heading", {
                "relative_yaw_deg": round(pair.relative_yaw_deg, 1), "prior_yaw_deg": round(prior_yaw, 1),
                "max_yaw_diff_deg": max_yaw_diff_deg}))  # fmt: skip
    return pruned
