"""The images SfM did not register and nothing placed (registration found no pose), with
``PickConfig.enabled``: each takes, among its own cross-view hypotheses, the one that its rank and the
site's placed cameras back most, not always its top-1. An image an unreliable submodel holds keeps its
top-1: its submodel's placements are weighed as a whole (``satsfm.alignment.decide``).

A collection's photos are taken where its other photos are: hypothesis k of an image at ENU position
``p_k`` is backed by ``w_k * (floor + sum_j exp(-|p_k - c_j|^2 / 2 b^2))``, ``c_j`` the placed
cameras (status ``aligned`` or ``aligned-registered``), ``b`` the bandwidth, ``w_k`` its weight in the
consensus (``decay ** rank_k``, or its calibrated probability relative to the image's best); ``floor``
keeps the rank deciding where no placed camera stands near any of them. A ``fallback`` hypothesis (a
backend's stand-in) is never taken over a real one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from satsfm.consensus.kde import Hypotheses


@dataclass(frozen=True)
class PickConfig:
    """How an image nothing placed chooses among its hypotheses (module docstring)."""

    enabled: bool = True
    """Off: it takes its top-1."""
    bandwidth_m: float = 10.0
    """A placed camera at distance ``d`` backs a hypothesis by ``exp(-d^2 / 2 b^2)``, m."""
    floor: float = 0.3
    """What a hypothesis with no placed camera near counts, so that with none near any, the rank decides."""


@dataclass(frozen=True)
class Pick:
    """The hypothesis an image takes."""

    index: int
    """Into the image's hypotheses (0: its top-1)."""
    share: float
    """Its backing's share of the backing of all the image's hypotheses, in (0, 1]."""
    placed_near: float
    """The placed cameras' weight near it (``sum_j exp(...)``)."""


def pick_hypothesis(hyps: Hypotheses, placed_en_m: np.ndarray, rank_weight_decay: float,
                    conf: PickConfig) -> Pick:  # fmt: skip
    """The hypothesis one image (``hyps`` holds one row) takes, given the placed cameras' ENU east and
    north ``placed_en_m`` ((M, 2), m); its top-1 when it has no real hypothesis or ``conf`` is off."""
    en = hyps.east_north_m[0]  # (K, 2), NaN where no real hypothesis
    real = ~np.isnan(en).any(axis=1)
    if not conf.enabled or not real.any():
        return Pick(0, 1.0, 0.0)
    placed_en_m = np.asarray(placed_en_m, float).reshape(-1, 2)
    d2 = ((en[real, None, :] - placed_en_m[None]) ** 2).sum(axis=-1)  # (K_real, M)
    near = np.exp(-d2 / (2 * conf.bandwidth_m**2)).sum(axis=1)
    backing = hyps.prior_weight(rank_weight_decay)[0, real] * (conf.floor + near)
    best = int(np.argmax(backing))
    return Pick(int(np.flatnonzero(real)[best]), float(backing[best] / backing.sum()), float(near[best]))
