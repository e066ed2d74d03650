"""Where a site's satellite image shows open ground rather than buildings, learned from the site's own
ground images.

A ground image that the ground texture alone localises tells, at its top-1 pose, which satellite pixels
are open ground (the BEV cells it sees ground in) and which are a building (the first metres behind the
facades that cut its ground off, ``bev.behind_facades``). Two things are kept of it: the colours of those
pixels, pooled over such images into ``P(ground | colour)``, and pixel by pixel how often each was seen
as ground and as building (8 bytes per raster pixel). A pixel's ``P(ground)`` is its sightings with its
colour's probability counting as ``colour_weight`` more, ``(n_ground + w P(ground | colour)) /
(n_ground + n_building + w)``: where the views looked, what they saw; elsewhere, the colour. That map is
what the matcher correlates the free space of views with little ground against (``classical``).

Colours are Lab, quantised to ``bins`` levels per axis, of the raster lightly blurred (its sensor noise
would spread one roof over many bins); a colour neither class has seen is 0.5. Measurements:
docs/experiments.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from satsfm.crossview.bev import BevGrid, overhead_px_of_cells, overhead_to_bev


def lab_of(image_rgb: np.ndarray, blur_px: float = 0.7) -> np.ndarray:
    """The Lab colours (float32 (H, W, 3), 0-255 per axis as OpenCV's 8-bit Lab) of a uint8 RGB image."""
    rgb = cv2.GaussianBlur(image_rgb, (0, 0), blur_px) if blur_px > 0 else image_rgb
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)


COLOUR_BINS = 16
"""Quantisation levels per Lab axis of the colour histograms."""


@dataclass(frozen=True)
class Sightings:
    """What one view saw at its pose on one raster (``view_sightings``): the colour bins (int64 (n,)) of the
    satellite pixels under its ground and building cells, and those pixels' (rows, cols) (int64 (2, m))
    inside the raster of ``raster_shape`` (H, W)."""

    raster_index: int
    raster_shape: tuple[int, int]
    ground_bins: np.ndarray
    building_bins: np.ndarray
    ground_px: np.ndarray
    building_px: np.ndarray

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays to store (``from_arrays`` reads them back)."""
        return {"raster": np.array([self.raster_index, *self.raster_shape]), "ground_bins": self.ground_bins,
                "building_bins": self.building_bins, "ground_px": self.ground_px,
                "building_px": self.building_px}  # fmt: skip

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Sightings:
        index, height, width = (int(v) for v in arrays["raster"])
        return cls(index, (height, width), arrays["ground_bins"], arrays["building_bins"], arrays["ground_px"],
                   arrays["building_px"])  # fmt: skip


def colour_bins(lab: np.ndarray, bins: int) -> np.ndarray:
    """Histogram bin (int (...)) of Lab colours (float (..., 3)), ``bins`` levels per axis."""
    q = np.clip(lab, 0, 255).astype(np.int64) * bins // 256
    return (q[..., 0] * bins + q[..., 1]) * bins + q[..., 2]


def view_sightings(raster_index: int, lab: np.ndarray, px_from_enu: np.ndarray, east_m: float, north_m: float,
                   heading_deg: float, grid: BevGrid, ground: np.ndarray, building: np.ndarray,
                   bins: int = COLOUR_BINS) -> Sightings:  # fmt: skip
    """The satellite pixels and their colours (``lab`` of the raster ``px_from_enu`` maps ENU into) under
    the cells of a camera's BEV (``grid``, at the raster's resolution; bool masks ``ground`` and
    ``building`` on it) placed at its pose."""
    building = building & ~ground
    colours = colour_bins(overhead_to_bev(lab, px_from_enu, (east_m, north_m), heading_deg, grid), bins)
    height, width = lab.shape[:2]
    col, row = overhead_px_of_cells(px_from_enu, (east_m, north_m), heading_deg, grid)
    col, row = np.rint(col).astype(np.int64), np.rint(row).astype(np.int64)  # the pixel each cell falls on
    inside = (row >= 0) & (row < height) & (col >= 0) & (col < width)
    ground_px, building_px = (np.stack([row[cells], col[cells]]) for cells in (ground & inside, building & inside))
    return Sightings(raster_index, (height, width), colours[ground], colours[building], ground_px, building_px)


@dataclass
class GroundMap:
    """Colour histograms of satellite pixels seen as open ground and as buildings, and per raster the
    sightings of each pixel as either ``(2, H, W)``."""

    bins: int = COLOUR_BINS
    colour_weight: float = 3.0
    ground: np.ndarray = field(init=False)
    building: np.ndarray = field(init=False)
    sightings: dict[int, np.ndarray] = field(default_factory=dict)
    images: int = 0

    def __post_init__(self) -> None:
        self.ground = np.zeros(self.bins**3)
        self.building = np.zeros(self.bins**3)

    def add(self, seen: Sightings) -> None:
        """Count what one view saw (``view_sightings``); counts add exactly, in any order."""
        np.add.at(self.ground, seen.ground_bins, 1.0)
        np.add.at(self.building, seen.building_bins, 1.0)
        counts = self.sightings.setdefault(seen.raster_index, np.zeros((2, *seen.raster_shape), np.float32))
        for k, (rows, cols) in enumerate((seen.ground_px, seen.building_px)):
            np.add.at(counts[k], (rows, cols), 1.0)
        self.images += 1

    def probability(self, raster_index: int, lab: np.ndarray) -> np.ndarray:
        """``P(ground)`` (float32 (H, W)) of a raster's pixels (its ``lab``): their sightings, and their colour's
        ``P(ground | colour)`` under equal priors from the normalised histograms (module docstring)."""
        p_ground = self.ground / max(self.ground.sum(), 1.0)
        p_building = self.building / max(self.building.sum(), 1.0)
        table = (p_ground + 1e-4) / (p_ground + p_building + 2e-4)
        by_colour = table[colour_bins(lab, self.bins)].astype(np.float32)
        if raster_index not in self.sightings:
            return by_colour
        seen_ground, seen_building = self.sightings[raster_index]
        w = self.colour_weight
        return (seen_ground + w * by_colour) / (seen_ground + seen_building + w)
