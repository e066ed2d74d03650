"""Pruning image-graph edges between look-alike images of different places (doppelgangers).

``prune_by_priors``: given pose priors (the cross-view stage's hypotheses), an edge between two
confidently localised images is cut when

- ``geo-distance``: they are farther apart than two cameras could see the same thing, or
- ``geo-heading``: the heading change their verified relative rotation implies disagrees with the
  priors' heading change. Identical facades on different buildings (turned to face another way) match
  as if seen from the same side: their relative yaw is near 0 where the priors say about 180 deg.

This is the paper's downstream resolution; every cut is recorded with its reason and numbers.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from satsfm.geo.angles import angle_diff_deg
from satsfm.sfm.colmap import VerifiedPair
from satsfm.sfm.pairs import Pair, PosePrior


@dataclass(frozen=True)
class PrunedPair:
    names: Pair
    reason: str
    detail: dict

    def to_dict(self) -> dict:
        return asdict(self)


def prune_by_priors(
    pairs: Iterable[VerifiedPair],
    priors: Mapping[str, PosePrior],
    *,
    max_distance_m: float,
    max_yaw_diff_deg: float,
    min_confidence: float,
) -> list[PrunedPair]:
    """The verified pairs to cut (see the module docstring). Only pairs whose two images both have a
    prior with ``confidence >= min_confidence`` are judged; ``priors`` are keyed by image stem."""
    pruned = []
    for pair in pairs:
        a, b = pair.names
        pa, pb = priors.get(Path(a).stem), priors.get(Path(b).stem)
        if pa is None or pb is None or min(pa.confidence, pb.confidence) < min_confidence:
            continue
        distance = float(np.hypot(pa.east_m - pb.east_m, pa.north_m - pb.north_m))
        if distance > max_distance_m:
            pruned.append(PrunedPair(pair.names, "geo-distance",
                                     {"distance_m": round(distance, 2), "max_distance_m": max_distance_m}))  # fmt: skip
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
