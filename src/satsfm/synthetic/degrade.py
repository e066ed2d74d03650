"""Image degradations for the `degraded` scenario: blur, JPEG crushing, over- and under-exposure."""

from __future__ import annotations

import cv2
import numpy as np

KINDS = ("blur", "jpeg", "overexposed", "underexposed")
DEGRADED_FRACTION = (0.0, 0.15, 0.3, 0.45, 0.6)  # by step 0..4


def degrade(rgb: np.ndarray, kind: str, rng: np.random.Generator) -> np.ndarray:
    """Apply one degradation of ``KINDS`` to a uint8 RGB image."""
    if kind == "blur":
        return cv2.GaussianBlur(rgb, (0, 0), rng.uniform(2.5, 4.0))
    if kind == "jpeg":
        quality = int(rng.integers(4, 10))
        ok, data = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, quality])
        assert ok
        return np.asarray(cv2.imdecode(data, cv2.IMREAD_UNCHANGED))
    img = rgb.astype(np.float64)
    if kind == "overexposed":
        img = img * rng.uniform(1.9, 2.6) + 20.0
    elif kind == "underexposed":
        img = img * rng.uniform(0.18, 0.3) + rng.normal(0.0, 3.0, img.shape)
    else:
        raise ValueError(f"unknown degradation {kind!r} (expected one of {', '.join(KINDS)})")
    return np.clip(img, 0, 255).round().astype(np.uint8)
