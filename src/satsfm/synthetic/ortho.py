"""True orthophotos of synthetic scenes, and the appearance gap between ortho and ground views."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from satsfm.synthetic.scene import Scene, Sun


@dataclass(frozen=True)
class OrthoLook:
    """How the satellite image differs from the ground views: another capture time and a worse sensor."""

    sun: Sun = Sun(azimuth_deg=205.0, elevation_deg=62.0)
    """The sun at the ortho's capture (the ground views have another)."""
    rgb_gains: tuple[float, float, float] = (1.06, 0.98, 0.90)
    """Colour balance of the satellite sensor."""
    gamma: float = 0.9
    """Tone curve exponent."""
    blur_px: float = 0.7
    """Gaussian blur of the ortho, px."""
    noise_sigma: float = 3.0
    """Gaussian sensor noise, grey levels."""
    lean_deg: float = 0.0
    """Off-nadir lean: roofs displaced by height * tan(lean) ..."""
    lean_azimuth_deg: float = 30.0
    """... towards this grid azimuth, with the walls in between showing."""


def render_ortho(scene: Scene, look: OrthoLook, gsd_m: float, rng: np.random.Generator) -> np.ndarray:
    """A north-up ortho ``(n, n, 3)`` uint8 over the scene's extent at ``gsd_m`` metres per pixel.

    Pixel ``[i, j]`` is centred at local ``x = (j + 0.5) gsd - h``, ``y = h - (i + 0.5) gsd``.
    Ground: the albedo with the ortho sun's shadows, area-reduced; roofs: their textures, warped.
    """
    he = scene.layout.half_extent_m
    n = int(round(2 * he / gsd_m))
    sun_dir = look.sun.direction
    img = scene.shadowed_albedo(look.sun, gsd_m).astype(np.float32) / 255.0
    img *= 0.45 + 0.55 * max(0.0, float(sun_dir[2]))
    roof_shade = 0.45 + 0.55 * max(0.0, float(sun_dir[2]))
    lean = np.tan(np.radians(look.lean_deg)) * np.array(
        [np.sin(np.radians(look.lean_azimuth_deg)), np.cos(np.radians(look.lean_azimuth_deg))]
    )

    def to_px(xy: np.ndarray) -> np.ndarray:
        return np.stack([(xy[..., 0] + he) / gsd_m - 0.5, (he - xy[..., 1]) / gsd_m - 0.5], -1)

    # Draw far buildings first so nearer roofs (in the lean direction) overwrite them.
    order = sorted(scene.layout.buildings, key=lambda b: -(b.cx * lean[0] + b.cy * lean[1]))
    for b in order:
        foot = b.footprint_xy
        shift = b.height * lean
        if look.lean_deg > 0:
            wall = np.mean(scene.facade(b, 0).reshape(-1, 3), axis=0) / 255.0 * 0.7
            hull = cv2.convexHull(to_px(np.vstack([foot, foot + shift])).astype(np.float32))
            cv2.fillPoly(img, [np.round(hull).astype(np.int32)], tuple(float(c) for c in wall))
        texel = gsd_m / 2.0
        roof = scene.roof(b, texel).astype(np.float32) / 255.0 * roof_shade
        yaw = np.radians(b.yaw_deg)
        c, s = np.cos(yaw), np.sin(yaw)
        # Roof texture pixel (col, row) -> local (x', y') -> local frame -> ortho pixel.
        to_local = np.array([[texel, 0.0, 0.5 * texel - b.half_w], [0.0, -texel, b.half_d - 0.5 * texel]])
        rot = np.array([[c, -s, b.cx + shift[0]], [s, c, b.cy + shift[1]]])
        to_ortho = np.array([[1.0 / gsd_m, 0.0, he / gsd_m - 0.5], [0.0, -1.0 / gsd_m, he / gsd_m - 0.5]])
        M = to_ortho @ np.vstack([rot, [0, 0, 1]]) @ np.vstack([to_local, [0, 0, 1]])
        warped = cv2.warpAffine(roof, M[:2], (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        mask = cv2.warpAffine(np.ones(roof.shape[:2], np.float32), M[:2], (n, n), flags=cv2.INTER_LINEAR)
        img = img * (1 - mask[..., None]) + warped
    return apply_look(img, look, rng)


def apply_look(img: np.ndarray, look: OrthoLook, rng: np.random.Generator) -> np.ndarray:
    """Colour gains, gamma, blur and sensor noise on a float RGB image in [0, 1]; returns uint8."""
    out = np.clip(img * np.asarray(look.rgb_gains, np.float32), 0.0, 1.0) ** look.gamma
    if look.blur_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), look.blur_px)
    out = out * 255.0 + rng.normal(0.0, look.noise_sigma, out.shape)
    return np.clip(out, 0, 255).round().astype(np.uint8)
