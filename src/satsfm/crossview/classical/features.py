"""What the classical matcher correlates: a feature image of a photo or an overhead image, and its
channels on a BEV grid."""

from __future__ import annotations

import cv2
import numpy as np

from satsfm.crossview.bev import BevGrid, excess_green, highpass
from satsfm.crossview.classical.config import ClassicalConfig


def feature_image(image_rgb: np.ndarray, feature: str) -> np.ndarray:
    """``exg`` (``bev.excess_green``) or ``gray`` levels of an RGB image, float32 ``(H, W)``."""
    if feature == "exg":
        return excess_green(image_rgb)
    return cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)


def channels(feature: np.ndarray, highpass_sigma_m: float, resolution_m: float,
              mask: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """What is correlated, ``(C, H, W)``: the feature (on a grid of ``resolution_m``), and with a
    ``highpass_sigma_m`` (0: none) its high-pass too."""
    if not highpass_sigma_m:
        return feature[None]
    return np.stack([feature, highpass(feature, highpass_sigma_m / resolution_m, mask)])


def bev_grid(conf: ClassicalConfig, resolution_m: float) -> BevGrid:
    """The BEV the matcher works on at a resolution."""
    return BevGrid(conf.half_width_m, conf.near_m, conf.far_m, resolution_m)


def radius_px(conf: ClassicalConfig, resolution_m: float) -> int:
    """The template radius in cells (the BEV's reach)."""
    return int(np.ceil(conf.far_m / resolution_m))
