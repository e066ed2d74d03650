"""The fine matcher's parts on features whose truth is known: its look-up peaks at the true pose (colour
features of a satellite image seen from a camera), and its refinement brings shifted and turned starts back
to the truth (satellite features against themselves)."""

import dataclasses

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.pipeline import search_area
from satsfm.io.site import load_site
from satsfm.learned.config import RefineConfig, RetrievalModelConfig
from satsfm.learned.data import enu_image
from satsfm.learned.fine import FineMatcher

MODEL = dataclasses.replace(RetrievalModelConfig(), feature_dim=8, headings=16, ground_mask=False)
CROP_M = 48.0


@pytest.fixture(scope="module")
def satellite(campus_walk):
    """The campus walk's satellite as an ENU image at the model's resolution."""
    site = load_site(campus_walk, require_rasters=True)
    return enu_image(search_area(site, CrossviewConfig()), MODEL.resolution_m)


def self_pair(satellite, east_m: float, north_m: float, heading_deg: float):
    """The satellite seen as a BEV from a camera at (east, north) looking at ``heading_deg``, and a
    ``CROP_M`` satellite crop centred on the camera: tensors as the model takes them, and the camera's pose
    in the crop's feature pixels."""
    conf, res = MODEL, MODEL.resolution_m
    rows, cols = int((conf.bev_far_m - conf.bev_near_m) / res), int(2 * conf.bev_half_width_m / res)
    forward = conf.bev_far_m - (np.arange(rows)[:, None] + 0.5) * res
    right = -conf.bev_half_width_m + (np.arange(cols)[None, :] + 0.5) * res
    t = np.radians(heading_deg)
    east = east_m + right * np.cos(t) + forward * np.sin(t)
    north = north_m - right * np.sin(t) + forward * np.cos(t)
    affine = satellite.px_from_enu_affine
    map_x = (affine[0, 0] * east + affine[0, 2]).astype(np.float32)
    map_y = (affine[1, 1] * north + affine[1, 2]).astype(np.float32)
    bev = cv2.remap(satellite.rgb, map_x, map_y, cv2.INTER_LINEAR)
    size = int(round(CROP_M / res))
    col, row = satellite.px_from_enu(east_m, north_m)
    col0, row0 = int(round(col)) - size // 2, int(round(row)) - size // 2
    crop, _ = satellite.crop(col0, row0, size)
    pose = [(col - col0 - 1.5) / 4, (row - row0 - 1.5) / 4, heading_deg]
    return (torch.from_numpy(bev).permute(2, 0, 1)[None], torch.ones(1, rows, cols),
            torch.from_numpy(crop).permute(2, 0, 1)[None], torch.tensor([pose], dtype=torch.float32))  # fmt: skip


def colour_features(rgb: torch.Tensor) -> torch.Tensor:
    """``(B, 3, H, W)`` -> ``(B, 3, H / 4, W / 4)``: each 4 x 4 block's mean colour less the image's, unit length."""
    return F.normalize(F.avg_pool2d(rgb - rgb.mean(dim=(2, 3), keepdim=True), 4), dim=1)


def features_of(satellite, poses):
    """Self-pairs at ``poses``: BEV colour features with their ground channel, the crops' colour features
    and the true poses ``(B, 3)``."""
    parts = [self_pair(satellite, *p) for p in poses]
    bev, valid, crop, truth = (torch.cat([p[k] for p in parts]) for k in range(4))
    bev_features = torch.cat([colour_features(bev), F.avg_pool2d(valid[:, None].float(), 4)], 1)
    return bev_features, colour_features(crop), truth


def test_the_look_up_peaks_at_the_true_shift_and_turn(satellite):
    """Starts 1 feature pixel east and 1 south of the truth, 4 deg clockwise, or 1 north and 4 deg
    counterclockwise: the look-up's best correlation lies at the shift and turn that undo it."""
    matcher = FineMatcher(MODEL, RefineConfig(lookup_radius_px=2, lookup_heading_step_deg=2.0,
                                              lookup_headings=5))  # fmt: skip
    bev_features, features, truth = features_of(satellite, [(-12.0, 20.0, 30.0), (6.0, -9.0, 250.0)])
    with torch.no_grad():
        cosines = matcher.lookup(bev_features, features, truth + torch.tensor([[1.0, 1.0, 4.0], [0.0, -1.0, -4.0]]))
    best = [np.unravel_index(int(c.argmax()), c.shape) for c in cosines]
    assert best[0] == (0, 1, 1)  # -4 deg, a pixel north, a pixel west
    assert best[1] == (4, 3, 2)  # +4 deg, a pixel south


def seen_from(features: torch.Tensor, col: float, row: float, heading_deg: float) -> torch.Tensor:
    """The BEV features a camera at feature pixel ``(col, row)`` looking at ``heading_deg`` sees of satellite
    features ``(1, D, H, W)`` (sampled at its BEV's feature pixel centres), with their ground channel."""
    conf, res = MODEL, MODEL.feature_resolution_m
    rows, cols = int((conf.bev_far_m - conf.bev_near_m) / res), int(2 * conf.bev_half_width_m / res)
    forward = conf.bev_far_m - (np.arange(rows)[:, None] + 0.5) * res
    right = -conf.bev_half_width_m + (np.arange(cols)[None, :] + 0.5) * res
    t = np.radians(heading_deg)
    at_col = col + (right * np.cos(t) + forward * np.sin(t)) / res
    at_row = row - (-right * np.sin(t) + forward * np.cos(t)) / res
    height, width = features.shape[-2:]
    where = torch.from_numpy(np.stack([at_col / (width - 1) * 2 - 1, at_row / (height - 1) * 2 - 1], -1)).float()
    seen = F.grid_sample(features, where[None], align_corners=True)
    return torch.cat([seen, torch.ones(1, 1, rows, cols)], 1)


def test_the_refinement_brings_shifted_and_turned_starts_back_to_the_truth():
    """Smooth random satellite features (8 channels, 96 m) seen from 16 cameras, each refinement started 2.5 m
    and 5 deg off (1.25 feature pixels along each axis, either way): at least 12 of the 16 refined poses lie
    within 0.5 m and 12 within 1 deg of the truth, and none farther than 1.25 m or 4 deg (the GRU's
    correction is zero untrained: this is the look-ups' own peak, 8 steps)."""
    rng = np.random.default_rng(0)
    size = 48
    noise = [cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0), 2.0) for _ in range(8)]
    features = F.normalize(torch.from_numpy(np.stack(noise))[None], dim=1)
    truth = torch.from_numpy(np.column_stack([rng.uniform(18, 30, (16, 2)), rng.uniform(0, 360, 16)])).float()
    bev_features = torch.cat([seen_from(features, *pose) for pose in truth.tolist()])
    start = truth + torch.from_numpy(np.column_stack([rng.choice([-1.25, 1.25], (16, 2)),
                                                      rng.choice([-5.0, 5.0], 16)])).float()  # fmt: skip
    matcher = FineMatcher(MODEL, RefineConfig(iterations=8))
    with torch.no_grad():
        pose = matcher.refine(bev_features, features.expand(16, -1, -1, -1), start)[-1]
    metres = (pose[:, :2] - truth[:, :2]).norm(dim=1) * MODEL.feature_resolution_m
    degrees = (pose[:, 2] - truth[:, 2]).abs()
    assert (metres < 0.5).sum() >= 12 and (degrees < 1.0).sum() >= 12
    assert metres.max() < 1.25 and degrees.max() < 4.0
