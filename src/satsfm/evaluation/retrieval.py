"""How well a backend retrieves satellite cells, against a site's ``reference/``: recall@K of a cell that
contains the camera (a hypothesis is right when the footprint of its cell holds the true camera
position), and whether the heading of the best-ranked right hypothesis lies within 22.5 deg of the truth."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.hypotheses import HypothesisSet
from satsfm.crossview.pipeline import search_area
from satsfm.geo.angles import angle_diff_deg
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.io.site import load_site

HEADING_WITHIN_DEG = 22.5


@dataclass(frozen=True)
class RetrievalScore:
    """Over a site's images with a reference pose: the share with a right cell in the top 1 and the top
    5, and the share whose best right hypothesis is also within ``HEADING_WITHIN_DEG``."""

    images: int
    recall_at_1: float
    recall_at_5: float
    heading_within: float


def _inside(footprint_enu_m: np.ndarray, east_m: float, north_m: float) -> bool:
    """Whether a point lies inside a convex quadrilateral (corners in order)."""
    edges = np.roll(footprint_enu_m, -1, axis=0) - footprint_enu_m
    to_point = np.array([east_m, north_m]) - footprint_enu_m
    cross = edges[:, 0] * to_point[:, 1] - edges[:, 1] * to_point[:, 0]
    return bool((cross >= 0).all() or (cross <= 0).all())


def score_retrieval(hyps: HypothesisSet, site_dir: str | Path, conf: CrossviewConfig | None = None) -> RetrievalScore:
    """The hypotheses' retrieval scores against the site's reference (its cells tiled with ``conf``'s
    cell size and overlap, as the hypotheses were)."""
    site = load_site(site_dir, require_rasters=True)
    area = search_area(site, conf or CrossviewConfig())
    footprints = {c.id: c.footprint_enu_m for c in area.cells}
    at_1, at_5, heading_ok, n = 0, 0, 0, 0
    for stem, ext in site.reference_extrinsics().items():
        image = hyps.images.get(stem)
        if image is None or not ext.has_orientation:
            continue
        n += 1
        east, north, _ = area.frame.enu_from_lla(ext.lat_deg, ext.lon_deg, 0.0)
        heading, _, _ = heading_pitch_roll_from_cam_from_enu(ext.cam_from_enu())
        ranks = [k for k, h in enumerate(image.hypotheses) if _inside(footprints[h.cell_id], east, north)]
        at_1 += bool(ranks) and ranks[0] == 0
        at_5 += bool(ranks) and ranks[0] < 5
        if ranks and ranks[0] < 5:
            best = image.hypotheses[ranks[0]]
            heading_ok += (
                best.heading_deg is not None and abs(angle_diff_deg(best.heading_deg, heading)) <= HEADING_WITHIN_DEG
            )
    share = (lambda k: k / n) if n else (lambda k: 0.0)
    return RetrievalScore(n, share(at_1), share(at_5), share(heading_ok))
