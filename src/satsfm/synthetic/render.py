"""A CPU ray caster for synthetic scenes: ground plane + oriented boxes, mip-mapped textures.

Camera model: OpenCV intrinsics with pixel centres at integer coordinates (``cx = W/2 - 0.5`` for a
centred principal point) and radial distortion. Rays are cast through pixel centres, undistorted;
``depth`` is the z-depth along the optical axis. All arrays are float32 structure-of-arrays with no BLAS
calls in the hot path, so one core renders 640x480 in a fraction of a second.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from satsfm.io.wriva import WrivaIntrinsics
from satsfm.synthetic import textures
from satsfm.synthetic.scene import N_FACES, Building, Scene, Sun

SKY_TOP = np.array([95, 140, 200], np.float32) / 255.0
SKY_HORIZON = np.array([205, 220, 235], np.float32) / 255.0
INSTANCE_SKY = -1
INSTANCE_GROUND = 0
_REMAP_COLS = 1024  # cv2.remap wants each map dimension below 32767
_UNDISTORT_ITERATIONS = 20  # |k1| <= 0.1, |k2| <= 0.05 at a 90 deg view: under 1e-3 px off after 20


def instance_id(building_index: int, face: int) -> int:
    """Instance-map value of a building face (ground is 0, sky -1)."""
    return 1 + building_index * N_FACES + face


def building_of_instance(instance: np.ndarray) -> np.ndarray:
    """Building index of each instance value (-1 for sky and ground)."""
    return np.where(instance >= 1, (instance - 1) // N_FACES, -1)


@dataclass(frozen=True)
class Camera:
    """A camera of a synthetic collection: OpenCV intrinsics (pixel centres at integers) with Brown radial
    distortion ``k1, k2`` (OpenCV's form: ``x_d = x (1 + k1 r^2 + k2 r^4)`` in normalised coordinates)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float) -> Camera:
        """A pinhole with square pixels, the principal point at the centre, this horizontal field of view."""
        f = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        return cls(width, height, f, f, width / 2.0 - 0.5, height / 2.0 - 0.5)

    @property
    def camera_matrix(self) -> np.ndarray:
        """The 3x3 pinhole matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """OpenCV ``[k1, k2, p1, p2, k3]``."""
        return np.array([self.k1, self.k2, 0.0, 0.0, 0.0])

    @property
    def intrinsics(self) -> WrivaIntrinsics:
        return WrivaIntrinsics(self.fx, self.fy, self.cx, self.cy, self.width, self.height, self.k1, self.k2)

    def pixel_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Normalised undistorted coordinates ``(x, y)`` (each ``(H, W)`` float32: the ray ``(x, y, 1)`` in
        camera axes) of every pixel centre."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        x, y = (u - self.cx) / self.fx, (v - self.cy) / self.fy
        if self.k1 or self.k2:
            xd, yd = x, y
            for _ in range(_UNDISTORT_ITERATIONS):  # fixed point of x = x_d / (1 + k1 r^2 + k2 r^4)
                r2 = x * x + y * y
                factor = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
                x, y = xd / factor, yd / factor
        return x.astype(np.float32), y.astype(np.float32)


@dataclass
class RenderResult:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 z-depth in metres, inf for sky
    instance: np.ndarray  # (H, W) int32: -1 sky, 0 ground, instance_id(b, f) for building faces

    @property
    def visible_buildings(self) -> list[int]:
        ids = np.unique(building_of_instance(self.instance))
        return [int(i) for i in ids if i >= 0]

    @property
    def visible_faces(self) -> list[tuple[int, int]]:
        """(building index, face) of every building surface in view."""
        return [divmod(int(v) - 1, N_FACES) for v in np.unique(self.instance) if v >= 1]


def build_pyramid(img: np.ndarray) -> list[np.ndarray]:
    """Mip levels by 2x area reduction down to a few texels."""
    levels = [img]
    while min(levels[-1].shape[:2]) > 4:
        h, w = levels[-1].shape[:2]
        levels.append(cv2.resize(levels[-1], ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA))
    return levels


def _remap(img: np.ndarray, col: np.ndarray, row: np.ndarray, border: int) -> np.ndarray:
    n = col.size
    rows = -(-n // _REMAP_COLS)
    pad = rows * _REMAP_COLS - n
    mx = np.pad(col.astype(np.float32), (0, pad)).reshape(rows, _REMAP_COLS)
    my = np.pad(row.astype(np.float32), (0, pad)).reshape(rows, _REMAP_COLS)
    out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=border)
    return out.reshape(rows * _REMAP_COLS, -1)[:n].astype(np.float32)


def sample_trilinear(pyramid: list[np.ndarray], col: np.ndarray, row: np.ndarray, lod: np.ndarray,
                     border: int = cv2.BORDER_REPLICATE) -> np.ndarray:  # fmt: skip
    """Sample a mip pyramid at level-0 texel coordinates (pixel centres at integers), blending the two
    levels around ``lod``. Returns ``(N, C)`` float32 in the texture's units."""
    lod = np.clip(lod, 0.0, len(pyramid) - 1.001)
    base = np.floor(lod).astype(int)
    frac = (lod - base).astype(np.float32)[:, None]
    channels = 1 if pyramid[0].ndim == 2 else pyramid[0].shape[2]
    out = np.zeros((col.size, channels), np.float32)
    for level in np.unique(base):
        sel = base == level
        samples = []
        for lv in (level, level + 1):
            # Levels are area-reduced to ceil(size / 2): use each level's true scale, not 2^-lv.
            sx, sy = pyramid[lv].shape[1] / pyramid[0].shape[1], pyramid[lv].shape[0] / pyramid[0].shape[0]
            samples.append(_remap(pyramid[lv], (col[sel] + 0.5) * sx - 0.5, (row[sel] + 0.5) * sy - 0.5, border))
        out[sel] = samples[0] * (1 - frac[sel]) + samples[1] * frac[sel]
    return out


class _RayBounds:
    """Per image column the range of its pixels' normalised ``x``, per row that of ``y``: the pixels whose
    rays may pass inside a box of normalised coordinates (the projection of a box lies inside that of its
    corners' bounding box)."""

    def __init__(self, x: np.ndarray, y: np.ndarray):
        self.height, self.width = x.shape
        self.col_x = x.min(axis=0), x.max(axis=0)
        self.row_y = y.min(axis=1), y.max(axis=1)

    def window(self, x_min: float, x_max: float, y_min: float, y_max: float) -> tuple[int, int, int, int] | None:
        cols = np.nonzero((self.col_x[1] >= x_min) & (self.col_x[0] <= x_max))[0]
        rows = np.nonzero((self.row_y[1] >= y_min) & (self.row_y[0] <= y_max))[0]
        if len(cols) == 0 or len(rows) == 0:
            return None
        return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


class Renderer:
    """Renders views of one :class:`Scene` lit by ``sun`` (pyramids are built once)."""

    def __init__(self, scene: Scene, sun: Sun):
        self.scene = scene
        self.sun = sun
        self.sun_dir = sun.direction.astype(np.float32)
        self.ground_pyramid = build_pyramid(scene.shadowed_albedo(sun))
        self.detail_pyramid = build_pyramid(scene.detail)
        self._facade_pyramids: dict[tuple[int, int], list[np.ndarray]] = {}

    def _facade_pyramid(self, b: Building, face: int) -> list[np.ndarray]:
        key = (b.id, face)
        if key not in self._facade_pyramids:
            self._facade_pyramids[key] = build_pyramid(self.scene.facade(b, face))
        return self._facade_pyramids[key]

    def render(self, camera: Camera, cam_from_world: np.ndarray, center: np.ndarray) -> RenderResult:
        """Render the view of a camera at ``center`` (local frame, metres) with rotation ``cam_from_world``."""
        H, W = camera.height, camera.width
        R = np.asarray(cam_from_world, np.float32)
        C = np.asarray(center, np.float32)
        uu, vv = camera.pixel_rays()
        # World direction of each pixel's ray with unit z in the camera: d = R^T (x, y, 1).
        dirs = [R[0, k] * uu + R[1, k] * vv + R[2, k] for k in range(3)]
        rays = _RayBounds(uu, vv)
        depth = np.full((H, W), np.inf, np.float32)
        instance = np.full((H, W), INSTANCE_SKY, np.int32)
        down = dirs[2] < -1e-6
        depth[down] = -C[2] / dirs[2][down]
        instance[down] = INSTANCE_GROUND
        for index, b in enumerate(self.scene.layout.buildings):
            self._intersect_box(index, b, rays, R, C, dirs, depth, instance)
        rgb = self._shade(camera, C, dirs, depth, instance)
        return RenderResult(rgb, depth, instance)

    def _box_window(self, b: Building, rays: _RayBounds, R: np.ndarray, C: np.ndarray) -> tuple | None:
        """Pixel rows/cols that can see the box, or None when it is wholly behind or outside the view."""
        foot = b.footprint_xy
        corners = np.array([[x, y, z] for x, y in foot for z in (0.0, b.height)], np.float32)
        cam = (corners - C) @ R.T
        if (cam[:, 2] <= 0.05).all():
            return None
        if (cam[:, 2] <= 0.05).any():
            return 0, rays.height, 0, rays.width
        x, y = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
        return rays.window(float(x.min()), float(x.max()), float(y.min()), float(y.max()))

    def _intersect_box(self, index, b, rays, R, C, dirs, depth, instance) -> None:
        window = self._box_window(b, rays, R, C)
        if window is None:
            return
        r0, r1, c0, c1 = window
        yaw = np.radians(b.yaw_deg)
        cs, sn = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
        dx, dy, dz = (d[r0:r1, c0:c1] for d in dirs)
        # Into the box frame (rotate by -yaw about z).
        qx, qy = cs * dx + sn * dy, -sn * dx + cs * dy
        px = cs * (C[0] - b.cx) + sn * (C[1] - b.cy)
        py = -sn * (C[0] - b.cx) + cs * (C[1] - b.cy)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_near = np.full(qx.shape, -np.inf, np.float32)
            t_far = np.full(qx.shape, np.inf, np.float32)
            face = np.zeros(qx.shape, np.int8)
            for axis, (p, q, lo, hi) in enumerate([(px, qx, -b.half_w, b.half_w), (py, qy, -b.half_d, b.half_d),
                                                   (C[2], dz, 0.0, b.height)]):  # fmt: skip
                inv = 1.0 / q
                t_lo, t_hi = (lo - p) * inv, (hi - p) * inv
                t_enter, t_exit = np.minimum(t_lo, t_hi), np.maximum(t_lo, t_hi)
                parallel = q == 0
                inside = (p >= lo) & (p <= hi)
                t_enter = np.where(parallel, np.where(inside, -np.inf, np.inf), t_enter)
                t_exit = np.where(parallel, np.where(inside, np.inf, -np.inf), t_exit)
                # Face hit when entering through this slab: +side when the ray travels towards -axis.
                f = (0 if axis == 0 else 1) if axis < 2 else 4
                this_face = np.where(q < 0, f, f + 2) if axis < 2 else np.full(q.shape, 4, np.int8)
                better = t_enter > t_near
                face = np.where(better, this_face, face).astype(np.int8)
                t_near = np.maximum(t_near, t_enter)
                t_far = np.minimum(t_far, t_exit)
        hit = (t_near <= t_far) & (t_near > 1e-4)
        closer = hit & (t_near < depth[r0:r1, c0:c1])
        depth[r0:r1, c0:c1][closer] = t_near[closer]
        instance[r0:r1, c0:c1][closer] = 1 + index * N_FACES + face[closer].astype(np.int32)

    def _shade(self, camera, C, dirs, depth, instance) -> np.ndarray:
        H, W = depth.shape
        rgb = np.empty((H * W, 3), np.float32)
        inst = instance.ravel()
        dx, dy, dz = (d.ravel() for d in dirs)
        norm = np.sqrt(dx * dx + dy * dy + dz * dz)
        # Sky: gradient by ray elevation.
        sky = inst == INSTANCE_SKY
        elev = np.clip(dz[sky] / norm[sky], 0.0, 1.0)[:, None] ** 0.6
        rgb[sky] = SKY_HORIZON * (1 - elev) + SKY_TOP * elev
        t = depth.ravel()
        pixel_m = t * norm / camera.fx  # footprint of one pixel across the ray, metres
        he, texel = self.scene.layout.half_extent_m, self.scene.ground_texel_m
        # Ground.
        g = inst == INSTANCE_GROUND
        if g.any():
            x, y = C[0] + t[g] * dx[g], C[1] + t[g] * dy[g]
            cos_inc = np.abs(dz[g]) / norm[g]
            footprint = pixel_m[g] / np.sqrt(np.maximum(cos_inc, 1e-3))
            albedo = sample_trilinear(self.ground_pyramid, (x + he) / texel - 0.5, (he - y) / texel - 0.5,
                                      np.log2(np.maximum(footprint / texel, 1e-6)))  # fmt: skip
            shade = 0.45 + 0.55 * max(0.0, float(self.sun_dir[2]))
            rgb[g] = albedo / 255.0 * shade * self._detail(x, y, footprint, offset=(0.0, 0.0))[:, None]
        # Building faces, one texture at a time.
        for value in np.unique(inst[inst >= 1]):
            sel = inst == value
            index, face = divmod(int(value) - 1, N_FACES)
            b = self.scene.layout.buildings[index]
            rgb[sel] = self._shade_face(b, face, C, dx[sel], dy[sel], dz[sel], t[sel], norm[sel], pixel_m[sel])
        return np.clip(rgb * 255.0, 0, 255).round().astype(np.uint8).reshape(H, W, 3)

    def _shade_face(self, b, face, C, dx, dy, dz, t, norm, pixel_m) -> np.ndarray:
        yaw = np.radians(b.yaw_deg)
        cs, sn = np.cos(yaw), np.sin(yaw)
        X, Y, Z = C[0] + t * dx, C[1] + t * dy, C[2] + t * dz
        px = cs * (X - b.cx) + sn * (Y - b.cy)
        py = -sn * (X - b.cx) + cs * (Y - b.cy)
        normal_local = [(1, 0), (0, 1), (-1, 0), (0, -1)]
        if face == 4:  # roof (only seen from above): columns along +x', row 0 at +y'
            u, v = px + b.half_w, b.half_d - py
            normal = np.array([0.0, 0.0, 1.0])
        else:
            nx, ny = normal_local[face]
            # Seen from outside, image right is (-n) x z: u runs along it from the face's left edge.
            u = [py + b.half_d, b.half_w - px, b.half_d - py, px + b.half_w][face]
            v = b.height - Z
            normal = np.array([cs * nx - sn * ny, sn * nx + cs * ny, 0.0])
        tex_texel = self.scene.facade_texel_m
        cos_inc = np.abs(normal[0] * dx + normal[1] * dy + normal[2] * dz) / norm
        footprint = pixel_m / np.sqrt(np.maximum(cos_inc, 1e-3))
        texture = build_pyramid(self.scene.roof(b, tex_texel)) if face == 4 else self._facade_pyramid(b, face)
        albedo = sample_trilinear(texture, u / tex_texel - 0.5, v / tex_texel - 0.5,
                                  np.log2(np.maximum(footprint / tex_texel, 1e-6)))  # fmt: skip
        shade = 0.45 + 0.55 * max(0.0, float(normal @ self.sun_dir))
        # Detail offset keyed by (style, face): copies stay identical, unrelated walls never share grain.
        offset = tuple(np.random.default_rng([b.style, face]).uniform(0, 1000, 2))
        return albedo / 255.0 * shade * self._detail(u, v, footprint, offset)[:, None]

    def _detail(self, u: np.ndarray, v: np.ndarray, footprint: np.ndarray, offset: tuple[float, float]) -> np.ndarray:
        """The grain factor ``1 + 0.6 (a + b - 1)`` from two taps of the tileable detail texture."""
        texel = textures.DETAIL_TEXEL_M
        lod = np.log2(np.maximum(footprint / texel, 1e-6))
        cu, cv_ = (u + offset[0]) / texel, (v + offset[1]) / texel
        a = sample_trilinear(self.detail_pyramid, cu, cv_, lod, cv2.BORDER_WRAP)[:, 0]
        c, s, k = np.cos(np.radians(37.0)), np.sin(np.radians(37.0)), 1.0 / 1.37
        b = sample_trilinear(self.detail_pyramid, k * (c * cu - s * cv_), k * (s * cu + c * cv_), lod - np.log2(1.37),
                             cv2.BORDER_WRAP)[:, 0]  # fmt: skip
        return 1.0 + 0.6 * (a / 255.0 + b / 255.0 - 1.0)
