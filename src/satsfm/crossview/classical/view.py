"""The photo side of the classical matcher: an image as the matcher sees it (undistorted, its feature,
its ground, its BEVs at the pitches it is tried at), and the cameras it is tried with."""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from satsfm.crossview.backends import Query
from satsfm.crossview.bev import (
    BevGrid,
    behind_facades,
    ground_mask,
    ground_texture,
    ground_to_bev,
    read_bgr,
    undistorted,
    with_ground_rows,
)
from satsfm.crossview.classical.config import ClassicalConfig
from satsfm.crossview.classical.features import bev_grid, channels, feature_image
from satsfm.crossview.vanishing import vertical_from_segments, vertical_segments
from satsfm.geo.orientation import pitch_roll_from_up

MAX_VANISHING_PITCH_DEG = 30.0
MAX_VANISHING_ROLL_DEG = 15.0


@dataclass
class View:
    """One ground image as the matcher sees it: its feature image, intrinsics, roll, camera height, and
    its BEVs (channels as ``_channels``) with their ground masks, each (pitch, grid) computed once: the
    coarse sweep and every fine refinement ask for the same few pitches."""

    image_bgr: np.ndarray
    feature: np.ndarray
    K: np.ndarray
    roll_deg: float
    camera_height_m: float
    ground_rows_px: np.ndarray | None
    highpass_sigma_m: float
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
            self._bevs[key] = (channels(bev, self.highpass_sigma_m, grid.resolution_m, valid), valid)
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


@dataclass
class Candidate:
    """One camera to try a view with: its view (K), pitches, and which pitch is SfM's (None: none is)."""

    view: View
    pitches: list[float]
    gravity_index: int | None
    description: str  # how its camera and pitch were had, for the status


@dataclass
class Prepared:
    stem: str
    candidates: list[Candidate]
    notes: list[str]


def prepare(query: Query, conf: ClassicalConfig, seed: int) -> Prepared | None:
    """The image as the matcher sees it, undistorted, with each camera to try: its own, or one per
    ``fov_search_hfov_deg`` when it is unknown; None when the image cannot be read."""
    image = read_bgr(query.image_path)
    if image is None:
        return None
    notes = []
    height, width = image.shape[:2]
    k = query.intrinsics
    if k is None:
        hfovs = conf.fov_search_hfov_deg
        cameras = [(pinhole(width, height, hfov), f"hfov {hfov:g} deg") for hfov in hfovs]
        notes.append(f"no intrinsics: field of view searched over {', '.join(f'{h:g}' for h in hfovs)} deg")
    else:
        image, K = undistorted(image, k)
        cameras = [(K, "")]
    ground_rows = query.ground_rows_px
    if ground_rows is not None and len(ground_rows) != width:
        ground_rows = None
        notes.append("SfM ground rows of another image width: ignored")
    height_m = conf.camera_height_m if query.camera_height_m is None else query.camera_height_m
    if query.camera_height_m is not None:
        notes.append(f"{height_m:.2f} m above the ground, as its aligned SfM model measured it")
    feature = feature_image(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), conf.feature)
    candidates = []
    for K, label in cameras:
        gravity_index = None
        if query.gravity_pitch_roll_deg is not None:
            pitch, roll = query.gravity_pitch_roll_deg
            pitches = [pitch + o for o in conf.gravity_pitch_offsets_deg]
            if 0.0 in conf.gravity_pitch_offsets_deg:
                gravity_index = conf.gravity_pitch_offsets_deg.index(0.0)
            how = "SfM gravity"
        elif conf.vanishing_point and (up := vertical(image, K, seed)) is not None:
            pitch, roll, _ = up
            pitches = [pitch + o for o in conf.vanishing_pitch_offsets_deg]
            how = f"pitch {pitch:.1f} deg, roll {roll:.1f} deg from the vertical vanishing point"
        else:
            pitches, roll = list(conf.pitch_candidates_deg), 0.0
            why = "no SfM gravity, no vertical vanishing point" if conf.vanishing_point else "no SfM gravity"
            how = f"pitch searched ({why})"
        view = View(image, feature, K, roll, height_m, ground_rows, conf.highpass_sigma_m)
        candidates.append(Candidate(view, pitches, gravity_index, "; ".join(filter(None, (label, how)))))
    return Prepared(query.stem, candidates, notes)


def pinhole(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """K of a centred pinhole camera with square pixels and this horizontal field of view."""
    f = width / 2 / np.tan(np.radians(hfov_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def ground_m2(prepared: Prepared, conf: ClassicalConfig) -> float:
    """How much ground the view's coarse BEV holds at its middle pitch (of its middle camera candidate)."""
    res = conf.coarse_resolution_m
    candidate = prepared.candidates[len(prepared.candidates) // 2]
    _, mask = candidate.view.bev(candidate.pitches[len(candidate.pitches) // 2], bev_grid(conf, res))
    return float(mask.sum()) * res * res


def vertical(image_bgr: np.ndarray, K: np.ndarray, seed: int,
             searches: Sequence[Mapping[str, Any]] = ({},)) -> tuple[float, float, int] | None:  # fmt: skip
    """Pitch and roll (deg) from the vertical vanishing point, by the first of ``searches`` (settings of
    ``vanishing.vertical_from_segments``, each over the same segments) that finds one giving a camera
    upright enough for a ground-level photo (``MAX_VANISHING_PITCH_DEG``, ``MAX_VANISHING_ROLL_DEG``), and
    that search's index; None when none does."""
    normals, length = vertical_segments(cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY), K)
    for index, search in enumerate(searches):
        up_cam = vertical_from_segments(normals, length, np.random.default_rng(seed), **search)
        if up_cam is None:
            continue
        pitch, roll = pitch_roll_from_up(up_cam)
        if abs(pitch) <= MAX_VANISHING_PITCH_DEG and abs(roll) <= MAX_VANISHING_ROLL_DEG:
            return pitch, roll, index
    return None
