"""Procedural textures for synthetic sites: ground albedo, facades, roofs and the SIFT detail layer.

Every texture is a float32 RGB array in [0, 1] (rows, cols, 3), row 0 at the top (north for ground and
roof textures, the top of the wall for facades), made from an explicit ``np.random.Generator``.
"""

from __future__ import annotations

import cv2
import numpy as np

# Texel sizes (metres per texel).
DETAIL_TEXEL_M = 0.012
DETAIL_SIZE = 1024


def value_noise(
    shape: tuple[int, int], rng: np.random.Generator, *, octaves: int = 6, base_cells: int = 4
) -> np.ndarray:
    """Fractal value noise in about [-1, 1]: cubic-upsampled random grids, amplitude halving per octave."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    amplitude, total = 1.0, 0.0
    for octave in range(octaves):
        cells = base_cells * 2**octave
        gh, gw = max(2, int(np.ceil(cells * h / max(h, w))) + 1), max(2, int(np.ceil(cells * w / max(h, w))) + 1)
        grid = rng.uniform(-1.0, 1.0, (gh, gw)).astype(np.float32)
        out += amplitude * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amplitude
        amplitude *= 0.5
    return out / total


def detail_texture(rng: np.random.Generator, size: int = DETAIL_SIZE) -> np.ndarray:
    """A tileable grain texture (uint8 gray, mean ~128, sd ~40) by spectral synthesis with 1/f^1.2 falloff.

    Frequencies below 1/64 cycles per texel are removed, so it adds fine features without changing the
    albedo's large-scale look.
    """
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f = np.hypot(fx, fy)
    amplitude = np.where(f >= 1.0 / 64.0, np.power(np.maximum(f, 1e-9), -1.2), 0.0)
    spectrum = amplitude * np.exp(2j * np.pi * rng.uniform(size=amplitude.shape))
    grain = np.fft.irfft2(spectrum, s=(size, size))
    grain = (grain - grain.mean()) / grain.std() * 40.0 + 128.0
    return np.clip(grain, 0, 255).astype(np.float32)


def _rgb(color: tuple[float, float, float]) -> np.ndarray:
    return np.asarray(color, np.float32) / 255.0


def paint_rect(img: np.ndarray, r0: int, r1: int, c0: int, c1: int, color: np.ndarray) -> None:
    r0, r1 = max(0, r0), min(img.shape[0], r1)
    c0, c1 = max(0, c0), min(img.shape[1], c1)
    if r1 > r0 and c1 > c0:
        img[r0:r1, c0:c1] = color


def facade_texture(width_m: float, height_m: float, texel_m: float, style_rng: np.random.Generator,
                   face_rng: np.random.Generator) -> np.ndarray:  # fmt: skip
    """A wall: base colour with noise, floor bands, a window grid with per-window variation, a door,
    signs with pseudo-text, posters and a drainpipe. ``style_rng`` fixes the look shared by copies of a
    building (doppelgangers); ``face_rng`` adds what differs between the faces of one style."""
    h, w = max(8, int(round(height_m / texel_m))), max(8, int(round(width_m / texel_m)))
    wall = _rgb(tuple(style_rng.uniform([120, 100, 80], [230, 215, 200])))
    img = np.empty((h, w, 3), np.float32)
    img[:] = wall
    img *= (1.0 + 0.12 * value_noise((h, w), face_rng, octaves=6, base_cells=6))[..., None]
    floor_m = style_rng.uniform(3.0, 3.8)
    win_w_m, win_h_m = style_rng.uniform(0.9, 1.8), style_rng.uniform(1.2, 1.9)
    spacing_m = win_w_m + style_rng.uniform(0.8, 2.2)
    frame = _rgb(tuple(style_rng.uniform(20, 240, 3)))
    glass = _rgb(tuple(style_rng.uniform([30, 40, 50], [90, 110, 130])))
    band = wall * style_rng.uniform(0.6, 0.85)
    n_floors = max(1, int(height_m // floor_m))
    n_cols = max(1, int((width_m - 1.0) // spacing_m))
    margin_m = (width_m - n_cols * spacing_m) / 2.0
    px = 1.0 / texel_m
    door_col = int(face_rng.integers(0, n_cols))
    for fl in range(n_floors):
        top_m = height_m - (fl + 1) * floor_m
        r_band = int((height_m - fl * floor_m) * px)
        paint_rect(img, r_band - int(0.18 * px), r_band, 0, w, band)
        for k in range(n_cols):
            c0 = int((margin_m + k * spacing_m + (spacing_m - win_w_m) / 2.0) * px)
            c1 = c0 + int(win_w_m * px)
            if fl == n_floors - 1 and k == door_col:  # ground-floor door
                paint_rect(img, int((height_m - 2.3) * px), h, c0 - 2, c1 + 2, frame)
                paint_rect(img, int((height_m - 2.2) * px), h, c0 + 3, c1 - 3, frame * 0.45)
                continue
            r0 = int((top_m + (floor_m - win_h_m) * 0.45) * px)
            r1 = r0 + int(win_h_m * px)
            paint_rect(img, r0 - 3, r1 + 3, c0 - 3, c1 + 3, frame)
            pane = glass * face_rng.uniform(0.7, 1.4)
            paint_rect(img, r0, r1, c0, c1, pane)
            kind = face_rng.integers(0, 4)
            if kind == 1:  # blinds
                for r in range(r0, r1, 6):
                    paint_rect(img, r, r + 3, c0, c1, frame * 0.9 + 0.1)
            elif kind == 2:  # curtains
                cw = int((c1 - c0) * face_rng.uniform(0.2, 0.4))
                curtain = _rgb(tuple(face_rng.uniform(60, 240, 3)))
                paint_rect(img, r0, r1, c0, c0 + cw, curtain)
                paint_rect(img, r0, r1, c1 - cw, c1, curtain)
            elif kind == 3:  # reflection wedge
                rr, cc = np.mgrid[r0 : min(r1, h), c0 : min(c1, w)]
                wedge = (cc - c0) + (rr - r0) * 0.6 < (c1 - c0) * face_rng.uniform(0.3, 0.8)
                img[rr[wedge], cc[wedge]] = np.minimum(1.0, pane + 0.35)
            paint_rect(img, (r0 + r1) // 2 - 1, (r0 + r1) // 2 + 2, c0, c1, frame)  # transom
    # Signs with pseudo-text on the ground floor.
    for _ in range(int(face_rng.integers(1, 4))):
        sw, sh = int(face_rng.uniform(1.5, 4.0) * px), int(face_rng.uniform(0.5, 0.9) * px)
        r0 = int((height_m - face_rng.uniform(2.6, 3.2)) * px)
        c0 = int(face_rng.uniform(0, max(1.0, width_m - sw / px)) * px)
        bg = _rgb(tuple(face_rng.uniform(0, 255, 3)))
        paint_rect(img, r0, r0 + sh, c0, c0 + sw, bg)
        ink = (1.0 - bg) * 0.9
        x = c0 + 4
        while x < c0 + sw - 8:
            gw, gh = int(face_rng.integers(4, 10)), int(sh * face_rng.uniform(0.4, 0.7))
            top = r0 + (sh - gh) // 2
            if face_rng.uniform() < 0.8:
                paint_rect(img, top, top + gh, x, x + 2, ink)
                paint_rect(
                    img, top + int(face_rng.integers(0, gh)), top + int(face_rng.integers(0, gh)) + 2, x, x + gw, ink
                )
            x += gw + int(face_rng.integers(2, 5))
    # Posters / graffiti ellipses low on the wall.
    for _ in range(int(face_rng.integers(1, 5))):
        center = (int(face_rng.uniform(0, w)), int((height_m - face_rng.uniform(0.4, 2.0)) * px))
        axes = (int(face_rng.uniform(0.2, 0.8) * px), int(face_rng.uniform(0.2, 0.6) * px))
        cv2.ellipse(
            img, center, axes, float(face_rng.uniform(0, 180)), 0, 360, tuple(face_rng.uniform(0, 1, 3).tolist()), -1
        )
    # A drainpipe.
    c = int(face_rng.uniform(0.1, 0.9) * w)
    paint_rect(img, 0, h, c, c + max(2, int(0.1 * px)), wall * 0.5)
    return np.clip(img, 0.0, 1.0)


def roof_texture(width_m: float, depth_m: float, texel_m: float, rng: np.random.Generator) -> np.ndarray:
    """Gravel noise, a parapet and HVAC boxes. Columns run along the building's +x', row 0 at the +y' edge."""
    h, w = max(4, int(round(depth_m / texel_m))), max(4, int(round(width_m / texel_m)))
    base = _rgb(tuple(rng.uniform([90, 90, 90], [170, 165, 160])))
    img = np.empty((h, w, 3), np.float32)
    img[:] = base
    img *= (1.0 + 0.15 * value_noise((h, w), rng, octaves=5, base_cells=4))[..., None]
    img *= (1.0 + 0.08 * rng.standard_normal((h, w))).astype(np.float32)[..., None]
    p = max(1, int(0.4 / texel_m))
    parapet = base * 1.25
    img[:p], img[-p:], img[:, :p], img[:, -p:] = parapet, parapet, parapet, parapet
    for _ in range(int(rng.integers(1, 5))):
        bw, bh = int(rng.uniform(1.0, 3.0) / texel_m), int(rng.uniform(1.0, 3.0) / texel_m)
        r0, c0 = int(rng.integers(p, max(p + 1, h - bh - p))), int(rng.integers(p, max(p + 1, w - bw - p)))
        paint_rect(img, r0, r0 + bh, c0, c0 + bw, _rgb((200, 200, 205)) * rng.uniform(0.8, 1.1))
        paint_rect(img, r0 + bh, r0 + bh + max(1, bh // 4), c0, c0 + bw, base * 0.45)  # its shadow
    return np.clip(img, 0.0, 1.0)


def ground_albedo(
    half_extent_m: float,
    texel_m: float,
    roads: list[tuple[str, float, float]],
    sidewalk_w_m: float,
    plazas: list[tuple[float, float, float, float]],
    rng: np.random.Generator,
) -> np.ndarray:
    """The ground's albedo as uint8 RGB, north-up, covering ``[-half_extent, half_extent]^2`` metres.

    ``roads`` are ``(axis, centre_m, width_m)`` full-length strips ("x": along x at y = centre, "y": along y
    at x = centre), each with ``sidewalk_w_m`` of tiled sidewalk on both sides; ``plazas`` are paved
    rectangles ``(x0, y0, x1, y1)``. Grass with fractal noise and patches of dirt, gravel and flowers
    fills the rest.
    """
    n = int(round(2 * half_extent_m / texel_m))
    px = 1.0 / texel_m

    def to_px(x_m: float, y_m: float) -> tuple[int, int]:
        return int(round((x_m + half_extent_m) * px)), int(round((half_extent_m - y_m) * px))

    img = np.empty((n, n, 3), np.float32)
    grass = np.array([0.30, 0.45, 0.18], np.float32)
    img[:] = grass
    img *= (1.0 + 0.35 * value_noise((n, n), rng, octaves=7, base_cells=6))[..., None]
    img[..., 0] *= 1.0 + 0.25 * value_noise((n, n), rng, octaves=4, base_cells=3)
    for _ in range(int(rng.integers(40, 60) * (half_extent_m / 100.0) ** 2)):
        kind = rng.integers(0, 3)
        color = [(0.45, 0.36, 0.26), (0.55, 0.54, 0.52), (0.70, 0.35, 0.45)][kind]
        center = to_px(*rng.uniform(-half_extent_m, half_extent_m, 2))
        axes = (int(rng.uniform(1.0, 6.0) * px), int(rng.uniform(1.0, 4.0) * px))
        shade = rng.uniform(0.85, 1.15)
        cv2.ellipse(img, center, axes, float(rng.uniform(0, 180)), 0, 360, tuple(shade * c for c in color), -1)
    for x0, y0, x1, y1 in plazas:
        c0, r0 = to_px(x0, y1)
        c1, r1 = to_px(x1, y0)
        _tiles(img, r0, r1, c0, c1, tile_px=int(0.8 * px), base=(0.62, 0.58, 0.52), rng=rng)
    for axis, centre, width in roads:  # sidewalks first, then the asphalt over crossings
        for side in (-1, 1):
            a, b = centre + side * width / 2, centre + side * (width / 2 + sidewalk_w_m)
            lo, hi = min(a, b), max(a, b)
            if axis == "x":
                _, r0 = to_px(0, hi)
                _, r1 = to_px(0, lo)
                _tiles(img, r0, r1, 0, n, tile_px=int(0.5 * px), base=(0.68, 0.67, 0.64), rng=rng)
            else:
                c0, _ = to_px(lo, 0)
                c1, _ = to_px(hi, 0)
                _tiles(img, 0, n, c0, c1, tile_px=int(0.5 * px), base=(0.68, 0.67, 0.64), rng=rng)
    asphalt_noise = value_noise((n, n), rng, octaves=6, base_cells=20)
    asphalt = np.zeros((n, n), bool)
    for axis, centre, width in roads:
        if axis == "x":
            _, r0 = to_px(0, centre + width / 2)
            _, r1 = to_px(0, centre - width / 2)
            asphalt[r0:r1, :] = True
        else:
            c0, _ = to_px(centre - width / 2, 0)
            c1, _ = to_px(centre + width / 2, 0)
            asphalt[:, c0:c1] = True
    img[asphalt] = (0.22 + 0.05 * asphalt_noise[asphalt])[:, None] * np.array([1.0, 1.0, 1.05], np.float32)
    line = np.array([0.92, 0.90, 0.80], np.float32)
    for axis, centre, width in roads:
        lw = max(1, int(0.15 * px))
        crossing = [c for a, c, _ in roads if a != axis]
        for offset in (-width / 2 + 0.3, width / 2 - 0.3, 0.0):
            dashed = offset == 0.0
            for s0 in np.arange(-half_extent_m, half_extent_m, 6.0 if dashed else 1e9):
                s1 = s0 + 3.0 if dashed else half_extent_m
                if any(abs(s - c) < width / 2 + 1.0 for c in crossing for s in (s0, s1)):
                    continue  # keep intersections free of lane markings
                if axis == "x":
                    c0, r = to_px(s0, centre + offset)
                    c1, _ = to_px(s1, 0)
                    paint_rect(img, r - lw // 2, r + lw - lw // 2, c0, c1, line)
                else:
                    c, r0 = to_px(centre + offset, s1)
                    _, r1 = to_px(0, s0)
                    paint_rect(img, r0, r1, c - lw // 2, c + lw - lw // 2, line)
        for _ in range(int(2 * half_extent_m / 25.0)):  # manholes
            s = rng.uniform(-half_extent_m, half_extent_m)
            lateral = centre + rng.uniform(-width / 4, width / 4)
            center = to_px(s, lateral) if axis == "x" else to_px(lateral, s)
            cv2.circle(img, center, int(0.35 * px), (0.12, 0.12, 0.13), -1)
            cv2.circle(img, center, int(0.35 * px), (0.30, 0.30, 0.30), max(1, int(0.05 * px)))
    img *= (1.0 + 0.06 * rng.standard_normal((n, n))).astype(np.float32)[..., None]  # per-texel grain
    return np.clip(img * 255.0, 0, 255).astype(np.uint8)


def _tiles(img: np.ndarray, r0: int, r1: int, c0: int, c1: int, *, tile_px: int, base: tuple, rng: np.random.Generator):
    """Paving of square tiles of slightly varying shade with dark joints."""
    r0, r1, c0, c1 = max(0, r0), min(img.shape[0], r1), max(0, c0), min(img.shape[1], c1)
    if r1 <= r0 or c1 <= c0:
        return
    rows, cols = r1 - r0, c1 - c0
    tile_px = max(2, tile_px)
    shade = rng.uniform(0.85, 1.12, ((rows // tile_px) + 2, (cols // tile_px) + 2)).astype(np.float32)
    rr = (np.arange(rows) + r0) // tile_px - r0 // tile_px
    cc = (np.arange(cols) + c0) // tile_px - c0 // tile_px
    block = shade[rr[:, None], cc[None, :]][..., None] * np.asarray(base, np.float32)
    joint_r = ((np.arange(rows) + r0) % tile_px) == 0
    joint_c = ((np.arange(cols) + c0) % tile_px) == 0
    block[joint_r] *= 0.6
    block[:, joint_c] *= 0.6
    img[r0:r1, c0:c1] = block
