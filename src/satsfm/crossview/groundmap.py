"""Where a site's satellite image shows open ground rather than buildings, learned from the site's own
ground images.

A ground image that the ground texture alone localises tells, at its top-1 pose, which satellite pixels
are open ground (the BEV cells it sees ground in) and which are a building (the first metres behind the
facades that cut its ground off, ``bev.behind_facades``). Their colours, pooled over such images, give
``P(ground | colour)`` for every satellite pixel: a map the matcher correlates the free space of views
with little ground against (``classical``). Colours are Lab, quantised to ``bins`` levels per axis, of
the raster lightly blurred (its sensor noise would spread one roof over many bins); a colour neither
class has seen is 0.5. (On four sites 8 and 24 levels were worse than 16: top-1 within 5 m 98 and 101
of 160 against 108; so was a 2 px blur of the map, 105.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from satsfm.crossview.bev import BevGrid, overhead_to_bev


def lab_of(image_rgb: np.ndarray, blur_px: float = 0.7) -> np.ndarray:
    """The Lab colours (float32 (H, W, 3), 0-255 per axis as OpenCV's 8-bit Lab) of a uint8 RGB image."""
    rgb = cv2.GaussianBlur(image_rgb, (0, 0), blur_px) if blur_px > 0 else image_rgb
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)


@dataclass
class GroundColours:
    """Colour histograms of satellite pixels seen as open ground and as buildings."""

    bins: int = 16
    ground: np.ndarray = field(init=False)
    building: np.ndarray = field(init=False)
    images: int = 0

    def __post_init__(self) -> None:
        self.ground = np.zeros(self.bins**3)
        self.building = np.zeros(self.bins**3)

    def index(self, lab: np.ndarray) -> np.ndarray:
        """Histogram bin (int (...)) of Lab colours (float (..., 3))."""
        q = np.clip(lab, 0, 255).astype(np.int64) * self.bins // 256
        return (q[..., 0] * self.bins + q[..., 1]) * self.bins + q[..., 2]

    def add_view(self, lab: np.ndarray, px_from_enu: np.ndarray, east_m: float, north_m: float, heading_deg: float,
                 grid: BevGrid, ground: np.ndarray, building: np.ndarray) -> None:  # fmt: skip
        """Count the satellite colours (``lab`` of the raster ``px_from_enu`` maps ENU into) under the cells of
        a camera's BEV (``grid``; bool masks ``ground`` and ``building`` on it) placed at its pose."""
        colours = self.index(overhead_to_bev(lab, px_from_enu, (east_m, north_m), heading_deg, grid))
        np.add.at(self.ground, colours[ground], 1.0)
        np.add.at(self.building, colours[building & ~ground], 1.0)
        self.images += 1

    def probability(self, lab: np.ndarray) -> np.ndarray:
        """``P(ground | colour)`` (float32 (H, W)) under equal priors, from the normalised histograms."""
        p_ground = self.ground / max(self.ground.sum(), 1.0)
        p_building = self.building / max(self.building.sum(), 1.0)
        table = (p_ground + 1e-4) / (p_ground + p_building + 2e-4)
        return table[self.index(lab)].astype(np.float32)
