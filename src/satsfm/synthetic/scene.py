"""The synthetic world: a textured ground plane with roads, and box buildings, in a local grid frame.

Frame: ``x = E - E0``, ``y = N - N0`` in UTM grid metres about the site centre ``(E0, N0)``, ``z`` up,
ground at ``z = 0``. Buildings are oriented boxes; their faces are numbered +x', +y', -x', -y', roof
(primed axes are the building's own, rotated by ``yaw_deg`` counter-clockwise from east).
Roads lie on a regular grid of blocks ``BLOCK_PITCH_M`` apart; camera paths loop around blocks on
the inner sidewalk.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from functools import cached_property

import numpy as np

from satsfm.synthetic import textures

BLOCK_PITCH_M = 52.0
ROAD_WIDTH_M = 8.0
SIDEWALK_WIDTH_M = 2.0
BLOCK_INNER_HALF_M = BLOCK_PITCH_M / 2 - ROAD_WIDTH_M / 2 - SIDEWALK_WIDTH_M  # 20 m: grass/buildings inside
LOOP_HALF_M = BLOCK_INNER_HALF_M + SIDEWALK_WIDTH_M / 2  # paths run along the middle of the inner sidewalk
N_FACES = 5  # +x', +y', -x', -y', roof


@dataclass(frozen=True)
class Building:
    """An oriented box standing on the ground. ``style`` fixes its look: equal style and size = identical."""

    id: int
    cx: float
    cy: float
    half_w: float  # along x'
    half_d: float  # along y'
    height: float
    yaw_deg: float
    style: int
    zone: int = 0

    def face_size_m(self, face: int) -> tuple[float, float]:
        """(width, height) of a face in metres; for the roof (width along x', depth along y')."""
        if face == 4:
            return 2 * self.half_w, 2 * self.half_d
        return (2 * self.half_d if face in (0, 2) else 2 * self.half_w), self.height

    @property
    def footprint_xy(self) -> np.ndarray:
        """The four ground corners ``(4, 2)`` counter-clockwise, starting at (+x', +y')."""
        c, s = np.cos(np.radians(self.yaw_deg)), np.sin(np.radians(self.yaw_deg))
        local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float) * [self.half_w, self.half_d]
        return local @ np.array([[c, s], [-s, c]]) + [self.cx, self.cy]


@dataclass(frozen=True)
class Loop:
    """A closed walking path around the block centred at ``(cx, cy)``: a rounded square of half size ``half_m``."""

    cx: float
    cy: float
    zone: int = 0
    half_m: float = LOOP_HALF_M
    corner_radius_m: float = 8.0

    @property
    def length_m(self) -> float:
        straight = 2 * (self.half_m - self.corner_radius_m)
        return 4 * straight + 2 * np.pi * self.corner_radius_m

    def point_at(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(N, 2)`` and unit tangents ``(N, 2)`` at arc lengths ``s_m``, counter-clockwise,
        starting at the west end of the south side's straight part."""
        s = np.mod(np.asarray(s_m, float), self.length_m)
        r, a = self.corner_radius_m, self.half_m - self.corner_radius_m
        side_len = 2 * a + np.pi * r / 2
        side = (s // side_len).astype(int)
        q = s - side * side_len - a  # offset along the side from its middle, corner starts at q = a
        local = np.zeros((s.size, 2))
        tangent = np.zeros((s.size, 2))
        straight = q <= a
        local[straight] = np.stack([q[straight], np.full(straight.sum(), -self.half_m)], -1)
        tangent[straight] = [1.0, 0.0]
        phi = (q[~straight] - a) / r  # angle turned in the corner
        local[~straight] = np.stack([a + r * np.sin(phi), -a - r * np.cos(phi)], -1)
        tangent[~straight] = np.stack([np.cos(phi), np.sin(phi)], -1)
        angle = side * np.pi / 2  # rotate the south side's parametrisation to the other sides
        c, sn = np.cos(angle), np.sin(angle)
        rot = lambda v: np.stack([c * v[:, 0] - sn * v[:, 1], sn * v[:, 0] + c * v[:, 1]], -1)  # noqa: E731
        return rot(local) + [self.cx, self.cy], rot(tangent)


@dataclass(frozen=True)
class Sun:
    azimuth_deg: float = 145.0
    """Clockwise from grid north."""
    elevation_deg: float = 50.0
    """Above the horizon."""

    @property
    def direction(self) -> np.ndarray:
        """Unit vector towards the sun in the local frame."""
        az, el = np.radians(self.azimuth_deg), np.radians(self.elevation_deg)
        return np.array([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])


@dataclass(frozen=True)
class Layout:
    """Everything geometric about a synthetic site (no pixels)."""

    half_extent_m: float
    buildings: tuple[Building, ...]
    loops: tuple[Loop, ...]
    plazas: tuple[tuple[float, float, float, float], ...] = ()
    roads: tuple[tuple[str, float, float], ...] = field(default=())

    def to_dict(self) -> dict:
        return {
            "half_extent_m": self.half_extent_m,
            "buildings": [asdict(b) for b in self.buildings],
            "loops": [asdict(loop) for loop in self.loops],
            "plazas": [list(p) for p in self.plazas],
            "roads": [list(r) for r in self.roads],
        }

    @property
    def doppelganger_groups(self) -> list[list[int]]:
        """Ids of buildings sharing a style and size (their faces are pixel-identical), groups of >= 2."""
        groups: dict[tuple, list[int]] = {}
        for b in self.buildings:
            groups.setdefault((b.style, b.half_w, b.half_d, b.height), []).append(b.id)
        return [ids for ids in groups.values() if len(ids) > 1]


def road_grid(half_extent_m: float) -> tuple[tuple[str, float, float], ...]:
    """Roads between blocks: centrelines at odd multiples of half the block pitch inside the site."""
    k_max = int(half_extent_m // BLOCK_PITCH_M) + 1
    centres = [(k + 0.5) * BLOCK_PITCH_M for k in range(-k_max, k_max)]
    centres = [c for c in centres if abs(c) < half_extent_m - ROAD_WIDTH_M]
    return tuple((axis, c, ROAD_WIDTH_M) for axis in ("x", "y") for c in centres)


def block_centres(half_extent_m: float) -> list[tuple[float, float]]:
    """Centres of the blocks that lie wholly inside the site."""
    k_max = int((half_extent_m - BLOCK_PITCH_M / 2) // BLOCK_PITCH_M)
    ks = range(-k_max, k_max + 1)
    return [(i * BLOCK_PITCH_M, j * BLOCK_PITCH_M) for j in ks for i in ks]


def random_block_buildings(cx: float, cy: float, rng: np.random.Generator, first_id: int, first_style: int,
                           zone: int = 0) -> list[Building]:  # fmt: skip
    """2-4 non-overlapping axis-aligned buildings set back >= 3 m from the block's sidewalk."""
    limit = BLOCK_INNER_HALF_M - 3.0
    placed: list[Building] = []
    extents: list[tuple[float, float, float, float]] = []  # world (x, y, half x, half y) of each placed box
    target = int(rng.integers(2, 5))
    for _ in range(40):
        if len(placed) >= target:
            break
        hx, hy = rng.uniform(3.0, 9.0), rng.uniform(3.0, 7.0)
        x = cx + rng.uniform(-limit + hx, limit - hx)
        y = cy + rng.uniform(-limit + hy, limit - hy)
        if any(abs(x - ex) < hx + ehx + 3.0 and abs(y - ey) < hy + ehy + 3.0 for ex, ey, ehx, ehy in extents):
            continue
        yaw = float(rng.choice([0.0, 90.0, 180.0, 270.0]))
        hw, hd = (hy, hx) if yaw in (90.0, 270.0) else (hx, hy)  # the box's own axes, footprint as drawn
        extents.append((x, y, hx, hy))
        placed.append(Building(first_id + len(placed), x, y, hw, hd, float(rng.uniform(6.0, 20.0)), yaw,
                               first_style + len(placed), zone))  # fmt: skip
    return placed


def campus_block(cx: float, cy: float, first_id: int, first_style: int, zone: int = 0) -> list[Building]:
    """The doppelganger block: two long buildings north and south that are copies of each other turned
    by 180 deg, and two small ones east and west that are copies too. Walking around the block, the
    facade seen from the north side is pixel-identical to the one seen from the south side."""
    big, small = first_style, first_style + 1
    spec = [
        (0.0, 10.5, 13.0, 4.5, 12.0, 0.0, big),
        (0.0, -10.5, 13.0, 4.5, 12.0, 180.0, big),
        (14.0, 0.0, 3.5, 3.5, 8.0, 0.0, small),
        (-14.0, 0.0, 3.5, 3.5, 8.0, 180.0, small),
    ]
    return [Building(first_id + k, cx + x, cy + y, hw, hd, h, yaw, style, zone)
            for k, (x, y, hw, hd, h, yaw, style) in enumerate(spec)]  # fmt: skip


@dataclass
class Scene:
    """A layout with its pixels: ground albedo (+ baked shadows for the ground views' sun), textures."""

    layout: Layout
    seed: int
    sun: Sun
    ground_texel_m: float = 0.1
    facade_texel_m: float = 0.04
    _facades: dict = field(default_factory=dict, repr=False)

    @cached_property
    def base_albedo(self) -> np.ndarray:
        """Ground albedo without shadows, uint8 RGB north-up."""
        rng = np.random.default_rng([self.seed, 1])
        return textures.ground_albedo(self.layout.half_extent_m, self.ground_texel_m, list(self.layout.roads),
                                      SIDEWALK_WIDTH_M, list(self.layout.plazas), rng)  # fmt: skip

    def shadowed_albedo(self, sun: Sun, texel_m: float | None = None) -> np.ndarray:
        """The ground albedo with building shadows for ``sun`` baked in, at ``texel_m`` (default: native)."""
        import cv2

        albedo = self.base_albedo
        if texel_m is not None and texel_m != self.ground_texel_m:
            n = int(round(2 * self.layout.half_extent_m / texel_m))
            albedo = cv2.resize(albedo, (n, n), interpolation=cv2.INTER_AREA)
        texel = texel_m or self.ground_texel_m
        return (albedo * self.shadow_factor(sun, texel)[..., None]).round().clip(0, 255).astype(np.uint8)

    def shadow_factor(self, sun: Sun, texel_m: float) -> np.ndarray:
        """Per-texel ground brightness factor (0.5 in shadow, 1 in the sun), softened by 2 texels."""
        import cv2

        he = self.layout.half_extent_m
        n = int(round(2 * he / texel_m))
        mask = np.zeros((n, n), np.float32)
        d = sun.direction
        shift = -d[:2] / max(d[2], 1e-3)  # ground offset of a point at height 1, along the shadow
        for b in self.layout.buildings:
            foot = b.footprint_xy
            pts = np.vstack([foot, foot + b.height * shift])
            hull = cv2.convexHull(((pts + [he, -he]) * [1, -1] / texel_m - 0.5).astype(np.float32))
            cv2.fillPoly(mask, [np.round(hull).astype(np.int32)], 1.0)
        return 1.0 - 0.5 * cv2.GaussianBlur(mask, (0, 0), 2.0)

    @cached_property
    def detail(self) -> np.ndarray:
        return textures.detail_texture(np.random.default_rng([self.seed, 2]))

    def facade(self, building: Building, face: int) -> np.ndarray:
        """uint8 RGB texture of a wall, identical for buildings of the same style and size."""
        width_m, height_m = building.face_size_m(face)
        key = (building.style, face, width_m, height_m)
        if key not in self._facades:
            style_rng = np.random.default_rng([self.seed, 3, building.style])
            face_rng = np.random.default_rng([self.seed, 4, building.style, face])
            tex = textures.facade_texture(width_m, height_m, self.facade_texel_m, style_rng, face_rng)
            self._facades[key] = (tex * 255).round().astype(np.uint8)
        return self._facades[key]

    def roof(self, building: Building, texel_m: float) -> np.ndarray:
        width_m, depth_m = building.face_size_m(4)
        rng = np.random.default_rng([self.seed, 5, building.style])
        return (textures.roof_texture(width_m, depth_m, texel_m, rng) * 255).round().astype(np.uint8)
