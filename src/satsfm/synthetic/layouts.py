"""Scenario layouts: which blocks hold which buildings, and where the cameras walk.

- campus: the doppelganger block (two pairs of identical buildings facing opposite streets) at the
  centre, one loop around it; random buildings in every other block.
- degraded, sparse: the campus site (degraded adds image degradations; sparse has few images).
- two-zones: two blocks 4 block pitches apart (zones 0 and 1), each with its own buildings and loop;
  every other block is an empty park, and a tall divider building (zone -1) runs north-south between
  them, so no surface is visible from both zones (each zone sees only its own face of the divider).
- large: the campus site with loops around the centre block and its four neighbours.
"""

from __future__ import annotations

import numpy as np

from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.scene import (
    BLOCK_INNER_HALF_M,
    BLOCK_PITCH_M,
    Building,
    Layout,
    Loop,
    block_centres,
    campus_block,
    random_block_buildings,
    road_grid,
)

APRON_M = 2.5  # paving around each building
WALKWAY_HALF_M = 1.5
DIVIDER_HALF_WIDTH_M = 3.0
DIVIDER_HEIGHT_M = 45.0


def _walkways(cx: float, cy: float) -> list[tuple[float, float, float, float]]:
    """A paved cross through the block, from sidewalk to sidewalk."""
    h = BLOCK_INNER_HALF_M
    return [
        (cx - h, cy - WALKWAY_HALF_M, cx + h, cy + WALKWAY_HALF_M),
        (cx - WALKWAY_HALF_M, cy - h, cx + WALKWAY_HALF_M, cy + h),
    ]


def _aprons(buildings: list[Building]) -> list[tuple[float, float, float, float]]:
    out = []
    for b in buildings:
        xy = b.footprint_xy
        (x0, y0), (x1, y1) = xy.min(0) - APRON_M, xy.max(0) + APRON_M
        out.append((float(x0), float(y0), float(x1), float(y1)))
    return out


def build_layout(conf: SynthConfig) -> Layout:
    rng = np.random.default_rng([conf.seed, 0])
    he = conf.half_extent_m
    buildings: list[Building] = []
    plazas: list[tuple[float, float, float, float]] = []
    P = BLOCK_PITCH_M

    def add_block(cx: float, cy: float, kind: str, zone: int = 0) -> None:
        style = 100 * (len(buildings) + 1)  # unique styles per block; copies only inside campus_block
        if kind == "campus":
            new = campus_block(cx, cy, len(buildings), style, zone)
        else:
            new = random_block_buildings(cx, cy, rng, len(buildings), style, zone)
        buildings.extend(new)
        plazas.extend(_walkways(cx, cy) + _aprons(new))

    if conf.scenario == "two-zones":
        zones = [(-2 * P, 0.0), (2 * P, 0.0)]
        for zone, (cx, cy) in enumerate(zones):
            add_block(cx, cy, "random", zone)
        loops = tuple(Loop(cx, cy, zone) for zone, (cx, cy) in enumerate(zones))
        buildings.append(Building(len(buildings), 0.0, 0.0, DIVIDER_HALF_WIDTH_M, he, DIVIDER_HEIGHT_M, 0.0,
                                  100 * (len(buildings) + 1), zone=-1))  # fmt: skip
        for cx, cy in block_centres(he):
            if (cx, cy) not in zones and rng.uniform() < 0.5:
                plazas.extend(_walkways(cx, cy))
    else:
        add_block(0.0, 0.0, "campus")
        for cx, cy in block_centres(he):
            if (cx, cy) != (0.0, 0.0):
                add_block(cx, cy, "random")
        centres = [(0.0, 0.0)]
        if conf.scenario == "large":
            centres += [(P, 0.0), (0.0, P), (-P, 0.0), (0.0, -P)]
        loops = tuple(Loop(cx, cy) for cx, cy in centres)
    return Layout(he, tuple(buildings), loops, tuple(plazas), road_grid(he))
