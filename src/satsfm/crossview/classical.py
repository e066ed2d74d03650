"""The ``classical`` backend: training-free ground-to-satellite matching by masked NCC of a BEV.

Per image (crossview_methods.md sections 2d and 6.3; what was tried and measured: docs/experiments.md):

1. BEV: the image, undistorted, is warped onto the ground plane (inverse perspective mapping) with its
   camera, the camera height prior ``camera_height_m`` and the pitch and roll of SfM's gravity when
   known, else of the vertical vanishing point (``satsfm.crossview.vanishing``), else each of
   ``pitch_candidates_deg``; an image with no camera is tried with each of ``fov_search_hfov_deg``. It is
   masked to the cells inside the image, within ``near_m`` .. ``far_m`` and on pixels that look like
   ground (``bev.ground_mask``: colour and the texture's foreshortening; in the columns where SfM saw
   facades meet the ground, below them: ``satsfm.sfm.ground``). Two channels are correlated: a feature
   (the excess-green index, which keeps its contrast across the sun and colour change between photo and
   ortho, or gray levels) and its high-pass (less a Gaussian of ``highpass_sigma_m``: the texture, where
   the layout of lawns and paths repeats from block to block).
2. For each heading of a sweep, the BEV turned north-up is a template with the camera at its centre,
   and each channel is correlated with the satellite's over all translations by FFT (masked NCC,
   Padfield 2012): with the template normalised inside mask ``M`` (``sum M T = 0``), ``NCC(t) = (S * MT)(t)
   / sqrt(((S^2 * M)(t) - (S * M)(t)^2 / n) sum M T^2)``; the score is the channels' mean. Headings 90 deg
   apart share one template, correlated exactly with the satellite turned the other way.
3. Coarse retrieval: the sweep at ``coarse_resolution_m`` over every raster, each 70 m cell ranked by
   its best NCC; the top-K cells with distinct peaks go on.
4. Fine: in each retrieved cell at full resolution, the heading about the coarse one, then the pitch,
   then a finer heading step, and a parabola through the peak's neighbours for the sub-pixel position.
5. The ground map (``localize_all``): views with under ``ground_map_below_m2`` of ground in view (a
   facade close by: their strip of ground fits along many buildings) wait; the others teach the site's
   ground map at their top-1 poses (``satsfm.crossview.groundmap``); then each waiting view is matched
   with a third channel too, its free space (1 on its ground, 0 on the ``building_depth_m`` behind the
   facades that cut it off, ``bev.behind_facades``) against the map's ``P(ground)``.

Score: the peak NCC. Confidence of the top-1: how far it stands above the best peak elsewhere,
``(peak - runner_up) / peak``, clipped to [0, 1].
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import ducc0.fft as dfft
import numpy as np

from satsfm.crossview.backends import Query, SearchArea, register
from satsfm.crossview.bev import (
    BevGrid,
    behind_facades,
    excess_green,
    ground_mask,
    ground_texture,
    ground_to_bev,
    highpass,
    with_ground_rows,
)
from satsfm.crossview.groundmap import GroundMap, lab_of
from satsfm.crossview.hypotheses import ImageHypotheses
from satsfm.crossview.vanishing import estimate_vertical
from satsfm.errors import SatsfmError
from satsfm.geo.orientation import pitch_roll_from_up
from satsfm.geo.raster import GeoRaster

NAME = "classical"
FEATURES = ("exg", "gray")
MAX_VANISHING_PITCH_DEG = 30.0
MAX_VANISHING_ROLL_DEG = 15.0


@dataclass(frozen=True)
class _Fourier:
    """``rfft2`` of each channel of an image ``(C, H, W)`` at the next fast size, for circular correlation."""

    spectra: np.ndarray  # (C, rows, cols // 2 + 1)
    shape: tuple[int, int]

    @classmethod
    def of(cls, image: np.ndarray) -> _Fourier:
        shape = (dfft.good_size(image.shape[1], True), dfft.good_size(image.shape[2], True))
        padded = np.zeros((len(image), *shape), np.float32)
        padded[:, : image.shape[1], : image.shape[2]] = image
        return cls(dfft.r2c(padded, axes=(1, 2)), shape)

    def kernel_spectra(self, kernels: np.ndarray) -> np.ndarray:
        """The spectra of ``kernels`` ``(N, k, k)`` turned by 180 deg, for correlation by a product with
        ``spectra``. The first pass runs over the kernels' rows only."""
        rows, cols = self.shape
        count, size = len(kernels), kernels.shape[-1]
        flipped = np.zeros((count, size, cols), np.float32)
        flipped[..., :size] = kernels[..., ::-1, ::-1]
        f_kernels = np.zeros((count, rows, cols // 2 + 1), np.complex64)
        f_kernels[:, :size] = dfft.r2c(flipped, axes=(2,))
        return dfft.c2c(f_kernels, axes=(1,), out=f_kernels)

    def inverse(self, products: np.ndarray, start: int, out_shape: tuple[int, int]) -> np.ndarray:
        """The correlations of the spectra ``products`` ``(N, rows, cols // 2 + 1)`` (overwritten): the
        outputs from ``start`` on along each axis, ``out_shape`` of them. The last pass runs over the
        output rows only."""
        dfft.c2c(products, axes=(1,), forward=False, inorm=2, out=products)
        columns = products[:, start : start + out_shape[0]]
        return dfft.c2r(columns, axes=(2,), lastsize=self.shape[1], forward=False, inorm=2)[
            ..., start : start + out_shape[1]
        ]


@dataclass
class _Template:
    """A template ``(C, k, k)`` and its mask ready to correlate: each channel zero-mean and of unit energy
    under the mask, stacked with the mask (``kernels``, ``(C + 1, k, k)``); their spectra per FFT shape
    as correlations ask for them."""

    kernels: np.ndarray
    n: float  # cells under the mask
    _spectra: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)

    @classmethod
    def of(cls, template: np.ndarray, mask: np.ndarray) -> _Template | None:
        """None when the mask holds under 50 cells or a channel is flat under it: no NCC to take."""
        n = float(np.count_nonzero(mask))
        if n < 50:
            return None
        m = mask.astype(np.float32)
        mean = (template * m).sum(axis=(1, 2), keepdims=True) / n
        t = (template - mean) * m
        energy = np.square(t, dtype=np.float64).sum(axis=(1, 2), keepdims=True)
        if not np.all(energy > 0):
            return None
        kernels = np.empty((len(template) + 1, *m.shape), np.float32)
        kernels[:-1] = t / np.sqrt(energy)
        kernels[-1] = m
        return cls(kernels, n)

    def spectra(self, fourier: _Fourier) -> np.ndarray:
        if fourier.shape not in self._spectra:
            self._spectra[fourier.shape] = fourier.kernel_spectra(self.kernels)
        return self._spectra[fourier.shape]


@dataclass(frozen=True)
class _Spectra:
    """An overhead feature image ``(C, H, W)`` with ``pad`` cells (the template radius) of context around
    it (reflected past a raster's edges). The FFTs of its channels and their squares are taken when
    first correlated with (of a raster at full resolution, only crops are: ``_refine``).
    Circular correlation of the next fast size wraps only the outputs of templates reaching past the
    padded image's end onto those reaching past its start: neither is kept (``ncc``), so no room for
    the template is added."""

    image: np.ndarray  # padded, (C, H + 2 pad, W + 2 pad)
    pad: int
    _turned: dict[int, _Spectra] = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def of(cls, image: np.ndarray, pad: int) -> _Spectra:
        return cls.of_padded(np.pad(image, ((0, 0), (pad, pad), (pad, pad)), mode="symmetric"), pad)

    @classmethod
    def of_padded(cls, padded: np.ndarray, pad: int) -> _Spectra:
        """From an image that carries ``pad`` cells of context on each side already (a crop of a padded one)."""
        g = np.array(padded, np.float32)
        g -= g.mean(axis=(1, 2), keepdims=True)  # NCC ignores an offset; float32 sums of squares keep their digits
        return cls(g, pad)

    @functools.cached_property
    def fourier(self) -> _Fourier:
        """Of the channels, then of their squares (for the local sums under a mask)."""
        return _Fourier.of(np.concatenate([self.image, np.square(self.image)]))

    def turned(self, quarter_turns: int) -> _Spectra:
        """The image turned counterclockwise by ``quarter_turns`` x 90 deg (as ``np.rot90``), with its own
        spectra, kept: the coarse satellite's are held four times."""
        q = quarter_turns % 4
        if q == 0:
            return self
        if q not in self._turned:
            image = np.ascontiguousarray(np.rot90(self.image, q, axes=(1, 2)))
            self._turned[q] = _Spectra(image, self.pad)
        return self._turned[q]

    def ncc(self, template: _Template | None, quarter_turns: int = 0) -> np.ndarray:
        """Masked NCC, the mean over the channels, with the template (its channels as this image's) turned
        clockwise by ``quarter_turns`` x 90 deg centred on every pixel of the unpadded image ``(H, W)``; -1
        everywhere for no template (``_Template.of``). A turned template is correlated exactly, on the
        image turned the other way, with the spectra of the template as it is: headings 90 deg apart
        share them, a quarter of the coarse sweep's kernel transforms."""
        h, w = self.image.shape[1] - 2 * self.pad, self.image.shape[2] - 2 * self.pad
        if template is None:
            return np.full((h, w), -1.0)
        if quarter_turns % 4:
            return np.rot90(self.turned(quarter_turns).ncc(template), -quarter_turns)
        channels, fourier = len(self.image), self.fourier
        f_kernels = template.spectra(fourier)
        start = template.kernels.shape[1] - 1  # the output whose template is centred on the first unpadded pixel
        st = fourier.inverse(fourier.spectra[:channels] * f_kernels[:channels], start, (h, w))  # S * MT
        sm, var = np.split(fourier.inverse(fourier.spectra * f_kernels[channels:], start, (h, w)), 2)  # S * M, S^2 * M
        np.square(sm, out=sm)
        sm /= template.n
        var -= sm
        st /= np.sqrt(np.maximum(var, 1e-3 * template.n, out=var), out=var)
        return st.sum(axis=0) / channels  # as st.mean(axis=0), to the bit, in half the time


def _channels(feature: np.ndarray, highpass_sigma_m: float | None, resolution_m: float,
              mask: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """What is correlated, ``(C, H, W)``: the feature (on a grid of ``resolution_m``), and with a
    ``highpass_sigma_m`` its high-pass too."""
    if highpass_sigma_m is None:
        return feature[None]
    return np.stack([feature, highpass(feature, highpass_sigma_m / resolution_m, mask)])


@dataclass(frozen=True)
class _Satellite:
    """One raster resampled to a resolution, its spectra, and the ENU <-> pixel affine maps."""

    spectra: _Spectra
    px_from_enu: np.ndarray  # 2x3: (col, row), pixel centres at integers, from (east, north)
    enu_from_px: np.ndarray  # 2x3
    scale: float  # resampled px per raster px
    resolution_m: float

    @property
    def up_azimuth_deg(self) -> float:
        """True azimuth of the pixel grid's up (minus rows): templates are turned by headings relative to it
        (a UTM raster's grid north is the meridian convergence off true north)."""
        east, north = -self.enu_from_px[:, 1]
        return float(np.degrees(np.arctan2(east, north)))


def _affine_px_from_enu(raster: GeoRaster, area: SearchArea, scale: float) -> np.ndarray:
    """A 2x3 affine fit of ENU -> pixel-centre coordinates (at ``scale`` px per raster px) through a
    5x5 grid of points: exact for a site-sized raster up to the projection's curvature (mm here)."""
    cols, rows = np.meshgrid(np.linspace(0, raster.width, 5), np.linspace(0, raster.height, 5))
    enu = raster.enu_from_pixel(area.frame, cols.ravel(), rows.ravel())
    a = np.column_stack([enu, np.ones(len(enu))])
    target = np.column_stack([cols.ravel(), rows.ravel()]) * scale - 0.5
    sol, *_ = np.linalg.lstsq(a, target, rcond=None)
    return sol.T


def _subpixel(ncc: np.ndarray, r: int, c: int) -> tuple[float, float]:
    """Parabola vertex through the peak and its neighbours along rows and columns."""

    def vertex(a: float, b: float, d: float) -> float:
        den = a - 2 * b + d
        return float(np.clip(0.5 * (a - d) / den, -0.5, 0.5)) if den < 0 else 0.0

    dr = vertex(ncc[r - 1, c], ncc[r, c], ncc[r + 1, c]) if 0 < r < ncc.shape[0] - 1 else 0.0
    dc = vertex(ncc[r, c - 1], ncc[r, c], ncc[r, c + 1]) if 0 < c < ncc.shape[1] - 1 else 0.0
    return r + dr, c + dc


def _quarter_turns(headings: Sequence[float]) -> list[tuple[float, list[tuple[int, int]]]]:
    """Headings grouped by their template: ``(base heading, [(index, quarter turns clockwise from the
    base)])``, a group for each heading modulo 90 deg that more than one share, else the heading alone."""
    groups: dict[float, list[tuple[int, float]]] = {}
    for i, heading in enumerate(headings):
        groups.setdefault(round(float(heading) % 90.0, 6), []).append((i, float(heading)))
    out = []
    for base, members in groups.items():
        if len(members) == 1:
            out.append((members[0][1], [(members[0][0], 0)]))
        else:
            out.append((base, [(i, round((heading - base) / 90.0) % 4) for i, heading in members]))
    return out


@dataclass(frozen=True)
class _Peak:
    score: float
    east_m: float
    north_m: float
    heading_deg: float
    pitch_deg: float
    raster_index: int
    candidate: int = 0  # which of the view's camera candidates (``_Prepared.candidates``) gave it


@dataclass
class _View:
    """One ground image as the matcher sees it: its feature image, intrinsics, roll, camera height, and
    its BEVs (channels as ``_channels``) with their ground masks, each (pitch, grid) computed once: the
    coarse sweep and every fine refinement ask for the same few pitches."""

    image_bgr: np.ndarray
    feature: np.ndarray
    K: np.ndarray
    roll_deg: float
    camera_height_m: float
    ground_rows_px: np.ndarray | None
    highpass_sigma_m: float | None
    _grounds: dict[float, np.ndarray] = field(default_factory=dict)
    _bevs: dict[tuple[float, BevGrid], tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    _occupancies: dict[tuple[float, BevGrid, float], tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    @functools.cached_property
    def texture(self) -> np.ndarray:
        """The ground mask's texture cue, the same at every pitch (``bev.ground_texture``)."""
        return ground_texture(self.image_bgr, self.K, self.roll_deg)

    def ground(self, pitch_deg: float) -> np.ndarray:
        """The pixels that look like ground (bool (H, W)), SfM's ground rows where it has them."""
        if pitch_deg not in self._grounds:
            mask = ground_mask(self.image_bgr, self.K, pitch_deg, self.roll_deg, texture=self.texture)
            if self.ground_rows_px is not None:
                mask = with_ground_rows(mask, self.ground_rows_px, self.K, pitch_deg, self.roll_deg)
            self._grounds[pitch_deg] = mask
        return self._grounds[pitch_deg]

    def bev(self, pitch_deg: float, grid: BevGrid) -> tuple[np.ndarray, np.ndarray]:
        """The BEV at this pitch and its mask: inside the image and on pixels that look like ground."""
        key = (pitch_deg, grid)
        if key not in self._bevs:
            args = (self.K, pitch_deg, self.roll_deg, self.camera_height_m, grid)
            bev, inside = ground_to_bev(self.feature, *args)
            on_ground, _ = ground_to_bev(self.ground(pitch_deg).astype(np.float32), *args)
            valid = inside & (on_ground > 0.5)
            self._bevs[key] = (_channels(bev, self.highpass_sigma_m, grid.resolution_m, valid), valid)
        return self._bevs[key]

    def occupancy(self, pitch_deg: float, grid: BevGrid, depth_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Free space on the BEV grid, ``(1, rows, cols)``: 1 where the view sees ground, 0 on the first
        ``depth_m`` behind the facades that cut it off (``bev.behind_facades``); and the mask of both."""
        key = (pitch_deg, grid, depth_m)
        if key not in self._occupancies:
            behind = behind_facades(self.ground(pitch_deg), self.K, pitch_deg, self.roll_deg, self.camera_height_m,
                                    depth_m)  # fmt: skip
            args = (self.K, pitch_deg, self.roll_deg, self.camera_height_m, grid)
            behind_bev, inside = ground_to_bev(behind.astype(np.float32), *args)
            _, free = self.bev(pitch_deg, grid)
            self._occupancies[key] = (free[None].astype(np.float32), free | (inside & (behind_bev > 0.5)))
        return self._occupancies[key]


@register(NAME)
class ClassicalBackend:
    name = NAME

    def __init__(self, *, top_k: int = 5, seed: int = 0, camera_height_m: float = 1.6, near_m: float = 3.0,
                 far_m: float = 40.0, half_width_m: float = 30.0, coarse_resolution_m: float = 1.0,
                 heading_step_deg: float = 5.0, pitch_candidates_deg: tuple[float, ...] = (-8.0, -6.0, -4.0, -2.0),
                 fov_search_hfov_deg: tuple[float, ...] = (45.0, 55.0, 65.0, 75.0, 85.0),
                 min_peak_separation_m: float = 10.0,
                 fine_radius_m: float = 4.0, feature: str = "exg",
                 gravity_pitch_offsets_deg: tuple[float, ...] = (-0.5, 0.0, 0.5),
                 vanishing_pitch_offsets_deg: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0),
                 refine_pitch_offsets_deg: tuple[float, ...] = (-0.5, -0.25, 0.0, 0.25, 0.5),
                 gravity_offset_heading_stride: int = 3,
                 highpass_sigma_m: float | None = 2.5, vanishing_point: bool = True, ground_map: bool = True,
                 ground_map_below_m2: float = 300.0, ground_map_min_images: int = 5,
                 building_depth_m: float = 4.0, occupancy_weight: float = 1.0) -> None:  # fmt: skip
        """Settings (the module docstring says where each acts). ``camera_height_m``: the height the
        cameras are taken to be held at, a prior (handheld photos: about 1.3-1.9 m), not an estimate.
        ``seed``: the vanishing point's RANSAC (a generator seeded anew for each image);
        ``vanishing_point=False`` searches ``pitch_candidates_deg`` wherever SfM gives no gravity.
        ``feature``: ``exg`` (excess green) or ``gray``, with its high-pass as a second channel unless
        ``highpass_sigma_m`` is ``None``. The coarse sweep tries SfM's pitch at every ``heading_step_deg``
        and each of ``gravity_pitch_offsets_deg`` about it at every ``gravity_offset_heading_stride``-th
        heading; a vanishing point's pitch with each of ``vanishing_pitch_offsets_deg`` at every heading;
        the fine stage the coarse pitch with each of ``refine_pitch_offsets_deg`` within
        ``fine_radius_m``. Coarse peaks closer than ``min_peak_separation_m`` are one place. ``ground_map``:
        views with less than ``ground_map_below_m2`` of ground in view wait for the site's ground map,
        taught by at least ``ground_map_min_images`` others (else they are matched alone), and are then
        matched with their free space too, ``building_depth_m`` of building behind their facades,
        weighted as ``occupancy_weight`` channels."""
        if feature not in FEATURES:
            raise SatsfmError(f"classical backend: unknown feature {feature!r} (expected one of {', '.join(FEATURES)})")
        self.feature, self.highpass_sigma_m = feature, highpass_sigma_m
        self.gravity_pitch_offsets_deg = tuple(gravity_pitch_offsets_deg)
        self.vanishing_pitch_offsets_deg = tuple(vanishing_pitch_offsets_deg)
        self.refine_pitch_offsets_deg = tuple(refine_pitch_offsets_deg)
        if gravity_offset_heading_stride < 1:
            raise SatsfmError("classical backend: gravity_offset_heading_stride must be >= 1, got "
                              f"{gravity_offset_heading_stride}")  # fmt: skip
        self.gravity_offset_heading_stride = int(gravity_offset_heading_stride)
        self.top_k, self.seed, self.camera_height_m = top_k, seed, camera_height_m
        self.near_m, self.far_m, self.half_width_m = near_m, far_m, half_width_m
        self.coarse_resolution_m, self.heading_step_deg = coarse_resolution_m, heading_step_deg
        self.pitch_candidates_deg, self.fov_search_hfov_deg = tuple(pitch_candidates_deg), tuple(fov_search_hfov_deg)
        self.min_peak_separation_m, self.fine_radius_m = min_peak_separation_m, fine_radius_m
        self.vanishing_point = vanishing_point
        self.ground_map, self.ground_map_below_m2 = ground_map, ground_map_below_m2
        self.ground_map_min_images, self.building_depth_m = ground_map_min_images, building_depth_m
        self.occupancy_weight = occupancy_weight
        self._satellites: dict[tuple[int, float], _Satellite] = {}
        self._rgbs: dict[int, np.ndarray] = {}
        self._labs: dict[int, np.ndarray] = {}  # while ``localize_all`` teaches and uses a ground map

    def _radius_px(self, resolution_m: float) -> int:
        return int(np.ceil(self.far_m / resolution_m))

    def _rgb(self, area: SearchArea, raster_index: int) -> np.ndarray:
        """A raster's pixels, read once for every resolution and the ground map."""
        if raster_index not in self._rgbs:
            self._rgbs[raster_index] = area.rasters[raster_index].read_rgb()
        return self._rgbs[raster_index]

    def _satellite(self, area: SearchArea, raster_index: int, resolution_m: float) -> _Satellite:
        key = (raster_index, resolution_m)
        if key not in self._satellites:
            raster = area.rasters[raster_index]
            feature = self._feature(self._rgb(area, raster_index))
            scale = float(np.mean(raster.gsd_m)) / resolution_m
            if abs(scale - 1.0) > 1e-6:
                feature = cv2.resize(feature, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            px_from_enu = _affine_px_from_enu(raster, area, scale)
            channels = _channels(feature, self.highpass_sigma_m, resolution_m)
            spectra = _Spectra.of(channels, self._radius_px(resolution_m))
            enu_from_px = cv2.invertAffineTransform(px_from_enu)
            self._satellites[key] = _Satellite(spectra, px_from_enu, enu_from_px, scale, resolution_m)
        return self._satellites[key]

    def _lab(self, area: SearchArea, raster_index: int) -> np.ndarray:
        """A raster's Lab colours (``groundmap.lab_of``)."""
        if raster_index not in self._labs:
            self._labs[raster_index] = lab_of(self._rgb(area, raster_index))
        return self._labs[raster_index]

    def _ground_probability(self, ground: _Ground, area: SearchArea, raster_index: int,
                            resolution_m: float) -> _Spectra:  # fmt: skip
        """The spectra of the ground map's ``P(ground)`` over a raster at a resolution."""
        key = (raster_index, resolution_m)
        if key not in ground.spectra:
            probability = ground.map.probability(raster_index, self._lab(area, raster_index))
            scale = self._satellite(area, raster_index, resolution_m).scale
            if abs(scale - 1.0) > 1e-6:
                probability = cv2.resize(probability, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            ground.spectra[key] = _Spectra.of(probability[None], self._radius_px(resolution_m))
        return ground.spectra[key]

    def _feature(self, image_rgb: np.ndarray) -> np.ndarray:
        if self.feature == "exg":
            return excess_green(image_rgb)
        return cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)

    def _template(self, bev: np.ndarray, mask: np.ndarray, heading_deg: float,
                  resolution_m: float) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """The BEV turned so that up is the pixel grid's up, ``heading_deg`` being relative to it:
        ``(2r+1)^2`` px with the camera at the centre pixel."""
        r = self._radius_px(resolution_m)
        d = np.arange(-r, r + 1) * resolution_m
        east, north = np.meshgrid(d, -d)  # row 0 is up
        h = np.radians(heading_deg)
        right = np.cos(h) * east - np.sin(h) * north
        forward = np.sin(h) * east + np.cos(h) * north
        col = ((right + self.half_width_m) / resolution_m - 0.5).astype(np.float32)
        row = ((self.far_m - forward) / resolution_m - 0.5).astype(np.float32)
        t = np.stack([cv2.remap(b, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT) for b in bev])
        # a template cell counts only when all four BEV cells it interpolates are valid
        m = cv2.remap(mask.astype(np.float32), col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT) > 0.999
        return t, m

    def _grid(self, resolution_m: float) -> BevGrid:
        return BevGrid(self.half_width_m, self.near_m, self.far_m, resolution_m)

    def _bevs(self, view: _View, pitches: list[float], resolution_m: float, free_space: bool) -> list[tuple]:
        """Per pitch: the BEV's channels, their mask, and with ``free_space`` its occupancy (``_View``)."""
        grid = self._grid(resolution_m)
        return [(*view.bev(p, grid), view.occupancy(p, grid, self.building_depth_m) if free_space else None)
                for p in pitches]  # fmt: skip

    def _sweep(self, spectra: _Spectra, bevs, headings, resolution_m: float, ground: _Spectra | None = None,
               strides: Sequence[int] | None = None):  # fmt: skip
        """Per pixel, the best NCC over headings x BEVs, and which heading and BEV gave it. With ``ground``
        (the ground map's spectra), each BEV's free space is correlated with it too, counting as
        ``occupancy_weight`` channels in the mean. Headings a multiple of 90 deg apart share one template,
        turned exactly (``_Spectra.ncc``). With ``strides``, BEV ``b`` is tried at every ``strides[b]``-th
        heading only."""
        best = which = None
        w = self.occupancy_weight
        headings = np.asarray(headings, float)
        for b, (bev, mask, free) in enumerate(bevs):
            subset = np.arange(0, len(headings), strides[b] if strides is not None else 1)
            for base, turns in _quarter_turns(headings[subset]):
                template = _Template.of(*self._template(bev, mask, base, resolution_m))
                free_template = _Template.of(*self._template(*free, base, resolution_m)) if ground is not None else None
                for j, q in turns:
                    i = int(subset[j])
                    ncc = spectra.ncc(template, q)
                    if ground is not None:
                        ncc = (len(bev) * ncc + w * ground.ncc(free_template, q)) / (len(bev) + w)
                    if best is None:
                        best, which = np.full_like(ncc, -np.inf), np.zeros(ncc.shape, np.int32)
                    better = ncc > best
                    np.copyto(which, b * len(headings) + i, where=better)
                    np.copyto(best, ncc, where=better)
        return best, headings[which % len(headings)], which // len(headings)

    def _coarse_peaks(self, area: SearchArea, prepared: _Prepared, ground: _Ground | None) -> list[_Peak]:
        """Each cell's best placement at the coarse resolution over every camera candidate, best first, one
        per distinct place; with ``ground``, the view's free space matched against that ground map too."""
        peaks = [p for c, candidate in enumerate(prepared.candidates)
                 for p in self._cell_peaks(area, candidate, c, ground)]  # fmt: skip
        peaks.sort(key=lambda p: -p.score)
        distinct: list[_Peak] = []
        for p in peaks:
            if all(
                np.hypot(p.east_m - q.east_m, p.north_m - q.north_m) >= self.min_peak_separation_m for q in distinct
            ):
                distinct.append(p)
        return distinct

    def _cell_peaks(self, area: SearchArea, candidate: _Candidate, index: int, ground: _Ground | None) -> list[_Peak]:
        """Each cell's best placement of one camera candidate at the coarse resolution.
        ``pitches[gravity_index]`` (when not None) is SfM's pitch, tried at every heading step, the others at
        every ``gravity_offset_heading_stride``-th."""
        res = self.coarse_resolution_m
        view, pitches, gravity_index = candidate.view, candidate.pitches, candidate.gravity_index
        headings = np.arange(0.0, 360.0, self.heading_step_deg)
        bevs = self._bevs(view, pitches, res, free_space=ground is not None)
        strides = [1 if gravity_index in (None, b) else self.gravity_offset_heading_stride for b in range(len(pitches))]
        peaks = []
        for k in range(len(area.rasters)):
            sat = self._satellite(area, k, res)
            ground_k = self._ground_probability(ground, area, k, res) if ground is not None else None
            best, best_h, best_b = self._sweep(sat.spectra, bevs, headings, res, ground_k, strides)
            for cell in area.cells:
                if cell.raster_index != k:
                    continue
                w = cell.window
                r0, c0 = int(w.row_off * sat.scale), int(w.col_off * sat.scale)
                r1 = min(best.shape[0], int(np.ceil((w.row_off + w.height) * sat.scale)))
                c1 = min(best.shape[1], int(np.ceil((w.col_off + w.width) * sat.scale)))
                if r1 <= r0 or c1 <= c0:
                    continue
                sub = best[r0:r1, c0:c1]
                i, j = np.unravel_index(int(np.argmax(sub)), sub.shape)
                r, c = r0 + i, c0 + j
                east, north = sat.enu_from_px @ [c, r, 1.0]
                heading = float(best_h[r, c]) + sat.up_azimuth_deg
                pitch = pitches[int(best_b[r, c])]
                peaks.append(_Peak(float(best[r, c]), float(east), float(north), heading, pitch, k, index))
        return peaks

    def _refine(self, area: SearchArea, view: _View, peak: _Peak, ground: _Ground | None) -> _Peak:
        """Full resolution around a coarse peak, one variable at a time: heading +-step by 1 deg at the
        coarse pitch, the refine pitches at that heading, heading +-1 by 0.25 deg; sub-pixel position.
        (Headings and pitches swept jointly took 2.5x as long, for the same best of the top 5 on three
        campus sites and one top-1 more within 5 m on two of them, out of 40.)"""
        sat = self._satellite(area, peak.raster_index, float(np.mean(area.rasters[peak.raster_index].gsd_m)))
        res = sat.resolution_m
        col, row = sat.px_from_enu @ [peak.east_m, peak.north_m, 1.0]
        half = int(np.ceil((self.fine_radius_m + self.coarse_resolution_m) / res))
        pad = sat.spectra.pad  # the template radius
        rows, cols = sat.spectra.image.shape[1] - 2 * pad, sat.spectra.image.shape[2] - 2 * pad
        r0, c0 = max(0, int(round(row)) - half), max(0, int(round(col)) - half)
        r1, c1 = min(rows, int(round(row)) + half + 1), min(cols, int(round(col)) + half + 1)
        # the window and one cell around it (for the sub-pixel parabola), with the padded context of each
        off_r, off_c = max(0, r0 - 1), max(0, c0 - 1)
        end_r, end_c = min(rows, r1 + 1), min(cols, c1 + 1)
        crop = np.s_[:, off_r : end_r + 2 * pad, off_c : end_c + 2 * pad]
        spectra = _Spectra.of_padded(sat.spectra.image[crop], pad)
        ground_crop = None
        if ground is not None:
            probability = self._ground_probability(ground, area, peak.raster_index, res)
            ground_crop = _Spectra.of_padded(probability.image[crop], pad)
        heading = peak.heading_deg - sat.up_azimuth_deg  # relative to the pixel grid's up
        pitch = peak.pitch_deg
        span = self.heading_step_deg
        stages = ((np.arange(-span, span + 0.5, 1.0), (0.0,)), ((0.0,), self.refine_pitch_offsets_deg),
                  (np.arange(-1.0, 1.125, 0.25), (0.0,)))  # fmt: skip
        for heading_offsets_deg, pitch_offsets_deg in stages:
            headings = heading + np.asarray(heading_offsets_deg)
            pitches = [pitch + o for o in pitch_offsets_deg]
            bevs = self._bevs(view, pitches, res, free_space=ground is not None)
            best, best_h, best_b = self._sweep(spectra, bevs, headings, res, ground_crop)
            inner = np.full(best.shape, -np.inf)
            inner[r0 - off_r : r1 - off_r, c0 - off_c : c1 - off_c] = best[
                r0 - off_r : r1 - off_r, c0 - off_c : c1 - off_c
            ]
            i, j = np.unravel_index(int(np.argmax(inner)), inner.shape)
            heading, pitch = float(best_h[i, j]), pitches[int(best_b[i, j])]
        ri, ci = _subpixel(best, int(i), int(j))
        east, north = sat.enu_from_px @ [ci + off_c, ri + off_r, 1.0]
        return _Peak(float(best[i, j]), float(east), float(north), heading + sat.up_azimuth_deg, pitch,
                     peak.raster_index, peak.candidate)  # fmt: skip

    def _vertical(self, image_bgr: np.ndarray, K: np.ndarray) -> tuple[float, float] | None:
        """Pitch and roll from the vertical vanishing point, when it is found and the camera it gives is
        upright enough for a ground-level photo (``MAX_VANISHING_PITCH_DEG``, ``MAX_VANISHING_ROLL_DEG``)."""
        gray = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY)
        up_cam = estimate_vertical(gray, K, np.random.default_rng(self.seed))
        if up_cam is None:
            return None
        pitch, roll = pitch_roll_from_up(up_cam)
        if abs(pitch) > MAX_VANISHING_PITCH_DEG or abs(roll) > MAX_VANISHING_ROLL_DEG:
            return None
        return pitch, roll

    def _prepare(self, query: Query) -> _Prepared | None:
        """The image as the matcher sees it, undistorted, with each camera to try: its own, or one per
        ``fov_search_hfov_deg`` when it is unknown; None when the image cannot be read."""
        image = cv2.imread(str(query.image_path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
        if image is None:
            return None
        notes = []
        height, width = image.shape[:2]
        k = query.intrinsics
        if k is None:
            hfovs = self.fov_search_hfov_deg
            cameras = [(self._pinhole(width, height, hfov), f"hfov {hfov:g} deg") for hfov in hfovs]
            notes.append(f"no intrinsics: field of view searched over {', '.join(f'{h:g}' for h in hfovs)} deg")
        else:
            if k.width and k.height and (k.width, k.height) != (width, height):
                k = k.scaled_to(width, height)
            if k.has_distortion:
                image = cv2.undistort(image, k.camera_matrix, k.opencv_distortion())
            cameras = [(k.camera_matrix, "")]
        ground_rows = query.ground_rows_px
        if ground_rows is not None and len(ground_rows) != width:
            ground_rows = None
            notes.append("SfM ground rows of another image width: ignored")
        feature = self._feature(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
        candidates = []
        for K, label in cameras:
            gravity_index = None
            if query.gravity_pitch_roll_deg is not None:
                pitch, roll = query.gravity_pitch_roll_deg
                pitches = [pitch + o for o in self.gravity_pitch_offsets_deg]
                if 0.0 in self.gravity_pitch_offsets_deg:
                    gravity_index = self.gravity_pitch_offsets_deg.index(0.0)
                how = "SfM gravity"
            elif self.vanishing_point and (vertical := self._vertical(image, K)) is not None:
                pitch, roll = vertical
                pitches = [pitch + o for o in self.vanishing_pitch_offsets_deg]
                how = f"pitch {pitch:.1f} deg, roll {roll:.1f} deg from the vertical vanishing point"
            else:
                pitches, roll = list(self.pitch_candidates_deg), 0.0
                why = "no SfM gravity, no vertical vanishing point" if self.vanishing_point else "no SfM gravity"
                how = f"pitch searched ({why})"
            view = _View(image, feature, K, roll, self.camera_height_m, ground_rows, self.highpass_sigma_m)
            candidates.append(_Candidate(view, pitches, gravity_index, "; ".join(filter(None, (label, how)))))
        return _Prepared(query.stem, candidates, notes)

    @staticmethod
    def _pinhole(width: int, height: int, hfov_deg: float) -> np.ndarray:
        """K of a centred pinhole camera with square pixels and this horizontal field of view."""
        f = width / 2 / np.tan(np.radians(hfov_deg) / 2)
        return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])

    def _ground_m2(self, prepared: _Prepared) -> float:
        """How much ground the view's coarse BEV holds at its middle pitch (of its middle camera candidate)."""
        res = self.coarse_resolution_m
        candidate = prepared.candidates[len(prepared.candidates) // 2]
        _, mask = candidate.view.bev(candidate.pitches[len(candidate.pitches) // 2], self._grid(res))
        return float(mask.sum()) * res * res

    def _match(self, prepared: _Prepared, area: SearchArea,
               ground: _Ground | None = None) -> tuple[ImageHypotheses, _Peak]:  # fmt: skip
        """The coarse sweep, the top-K cells refined (with ``ground``, the free space against that ground map
        too); the hypotheses and the top-1 peak."""
        coarse = self._coarse_peaks(area, prepared, ground)[: self.top_k]
        fine = sorted((self._refine(area, prepared.candidates[p.candidate].view, p, ground) for p in coarse),
                      key=lambda p: -p.score)  # fmt: skip
        hyps = tuple(area.hypothesis(p.east_m, p.north_m, p.heading_deg, p.score, NAME) for p in fine)
        runner_up = fine[1].score if len(fine) > 1 else 0.0
        confidence = float(np.clip((fine[0].score - runner_up) / max(fine[0].score, 1e-6), 0.0, 1.0))
        how = prepared.candidates[fine[0].candidate].description
        notes = prepared.notes + ([how] if how != "SfM gravity" else [])
        status = "ok" if not notes else "; ".join(notes)
        return ImageHypotheses(prepared.stem, hyps, fine[0].pitch_deg, status, confidence), fine[0]

    def _teach(self, ground_map: GroundMap, area: SearchArea, view: _View, top: _Peak) -> None:
        """Add what a view sees at its top-1 pose to the ground map."""
        k = top.raster_index
        sat = self._satellite(area, k, float(np.mean(area.rasters[k].gsd_m)))
        grid = self._grid(sat.resolution_m)
        _, ground = view.bev(top.pitch_deg, grid)
        _, seen = view.occupancy(top.pitch_deg, grid, self.building_depth_m)
        ground_map.add_view(k, self._lab(area, k), sat.px_from_enu, top.east_m, top.north_m, top.heading_deg,
                            grid, ground, seen)  # fmt: skip

    def localize(self, query: Query, area: SearchArea) -> ImageHypotheses:
        """One image on its own: the ground texture only (``localize_all`` adds the ground map)."""
        prepared = self._prepare(query)
        return _unreadable(query.stem, area) if prepared is None else self._match(prepared, area)[0]

    def localize_all(self, queries: Sequence[Query], area: SearchArea,
                     progress: Callable[[str], None] = lambda stem: None) -> dict[str, ImageHypotheses]:  # fmt: skip
        """Every image; with ``ground_map``, those with little ground in view after the others, with the
        ground map they taught. ``progress(stem)`` is called as each image is done."""
        results: dict[str, ImageHypotheses] = {}

        def done(stem: str, result: ImageHypotheses) -> None:
            results[stem] = result
            progress(stem)

        waiting: list[tuple[Query, float]] = []
        ground_map = GroundMap()
        for query in queries:
            prepared = self._prepare(query)
            if prepared is None:
                done(query.stem, _unreadable(query.stem, area))
            elif self.ground_map and (ground_m2 := self._ground_m2(prepared)) < self.ground_map_below_m2:
                waiting.append((query, ground_m2))
            else:
                result, top = self._match(prepared, area)
                if self.ground_map:
                    self._teach(ground_map, area, prepared.candidates[top.candidate].view, top)
                done(query.stem, result)
        ground = _Ground(ground_map) if ground_map.images >= self.ground_map_min_images else None
        for query, ground_m2 in waiting:
            # read again rather than held: a view holds its image, feature and BEVs, and a site may have hundreds
            prepared = self._prepare(query)
            if prepared is None:  # read once already: gone since
                done(query.stem, _unreadable(query.stem, area))
                continue
            if ground is not None:
                prepared.notes.append(f"{ground_m2:.0f} m2 of ground in view: matched with its free space against "
                                      f"the ground map of {ground_map.images} images")  # fmt: skip
            else:
                prepared.notes.append(f"{ground_m2:.0f} m2 of ground in view; no ground map (taught by "
                                      f"{ground_map.images} images, needs {self.ground_map_min_images})")  # fmt: skip
            done(query.stem, self._match(prepared, area, ground)[0])
        self._labs.clear()  # 12 bytes per raster pixel, needed again only by the next site's ground map
        return {q.stem: results[q.stem] for q in queries}


@dataclass
class _Ground:
    """A site's ground map while ``localize_all`` matches the waiting views with it, and the spectra of its
    ``P(ground)`` per raster and resolution as the sweeps ask for them."""

    map: GroundMap
    spectra: dict[tuple[int, float], _Spectra] = field(default_factory=dict)


@dataclass
class _Candidate:
    """One camera to try a view with: its view (K), pitches, and which pitch is SfM's (None: none is)."""

    view: _View
    pitches: list[float]
    gravity_index: int | None
    description: str  # how its camera and pitch were had, for the status


@dataclass
class _Prepared:
    stem: str
    candidates: list[_Candidate]
    notes: list[str]


def _unreadable(stem: str, area: SearchArea) -> ImageHypotheses:
    """The fallback of an image that cannot be read: one hypothesis at the search area's centre."""
    east_min, east_max, north_min, north_max = area.bounds_enu_m
    centre = area.hypothesis((east_min + east_max) / 2, (north_min + north_max) / 2, 0.0, -1.0, "fallback")
    return ImageHypotheses(stem, (centre,), 0.0, "fallback: image unreadable, site centre", 0.0)
