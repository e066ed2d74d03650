"""Image pairs to match: from global-descriptor retrieval, from pose priors, and their pair files.

A pair is an ordered tuple of image names ``(a, b)`` with ``a < b``; a pair list has no duplicates.
Pair files have one ``name0 name1`` per line (COLMAP's ``match_list_path`` and hloc's format), so
image names must not contain spaces.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from satsfm.errors import SatsfmError
from satsfm.geo.angles import angle_diff_deg

Pair = tuple[str, str]


@dataclass(frozen=True)
class PosePrior:
    """A prior horizontal position (ENU metres) and heading of one image."""

    east_m: float
    north_m: float
    heading_deg: float


def ordered(a: str, b: str) -> Pair:
    return (a, b) if a < b else (b, a)


def unique_pairs(pairs: Iterable[Pair]) -> list[Pair]:
    """Ordered, de-duplicated, self-pairs dropped, sorted."""
    return sorted({ordered(a, b) for a, b in pairs if a != b})


def exhaustive_pairs(names: Sequence[str]) -> list[Pair]:
    return unique_pairs(itertools.combinations(names, 2))


def pairs_from_retrieval(names: Sequence[str], neighbors: Sequence[Sequence[int]]) -> list[Pair]:
    """Each image with its retrieved neighbours (indices into ``names``), symmetrised."""
    return unique_pairs((names[i], names[j]) for i, row in enumerate(neighbors) for j in row)


def pairs_from_poses(
    priors: Mapping[str, PosePrior], num_neighbors: int, max_distance_m: float, max_heading_diff_deg: float
) -> list[Pair]:
    """Each image with its ``num_neighbors`` nearest cameras within ``max_distance_m`` whose heading
    differs by at most ``max_heading_diff_deg`` (hloc's pairs_from_poses on (x, y, heading) priors)."""
    names = sorted(priors)
    if len(names) < 2:
        return []
    xy = np.array([[priors[n].east_m, priors[n].north_m] for n in names])
    heading = np.array([priors[n].heading_deg for n in names])
    dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    turn = np.abs(angle_diff_deg(heading[:, None], heading[None]))
    dist[(turn > max_heading_diff_deg) | (dist > max_distance_m)] = np.inf
    np.fill_diagonal(dist, np.inf)
    pairs = []
    for i, row in enumerate(dist):
        for j in np.argsort(row, kind="stable")[:num_neighbors]:
            if np.isfinite(row[j]):
                pairs.append((names[i], names[j]))
    return unique_pairs(pairs)


def write_pairs(path: str | Path, pairs: Iterable[Pair]) -> Path:
    path = Path(path)
    lines = []
    for a, b in pairs:
        if " " in a or " " in b:
            raise SatsfmError(f"image names in pair files cannot contain spaces: {a!r}, {b!r}")
        lines.append(f"{a} {b}\n")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(lines))
    return path


def read_pairs(path: str | Path) -> list[Pair]:
    path = Path(path)
    pairs = []
    for k, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 2:
            raise SatsfmError(f"{path}:{k}: expected 'name0 name1', got {line!r}")
        pairs.append((parts[0], parts[1]))
    return pairs
