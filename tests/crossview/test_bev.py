"""The ground-image BEV and the overhead crop agree on a textured plane seen by a known camera."""

import cv2
import numpy as np
import pytest

from satsfm.crossview.bev import (
    BevGrid,
    behind_facades,
    excess_green,
    ground_to_bev,
    highpass,
    horizon_rows,
    masked_ncc,
    overhead_to_bev,
    texture_anisotropy,
    with_ground_rows,
)
from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll

GSD_M = 0.1
HALF_EXTENT_M = 40.0


def _overhead(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A random smooth texture over [-40, 40]^2 m at 0.1 m and its metric-to-pixel affine."""
    rng = np.random.default_rng(seed)
    n = int(2 * HALF_EXTENT_M / GSD_M)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (n, n)).astype(np.float32), (0, 0), 4.0)
    px_from_xy = np.array([[1 / GSD_M, 0, HALF_EXTENT_M / GSD_M - 0.5], [0, -1 / GSD_M, HALF_EXTENT_M / GSD_M - 0.5]])
    return texture, px_from_xy


def _ground_image(texture, px_from_xy, center_xy, heading_deg, pitch_deg, roll_deg, height_m, K, size):
    """Ray-cast a pinhole camera onto the textured plane z = 0 (sky pixels are 0)."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays = rays_cam @ cam_from_enu_from_heading_pitch_roll(heading_deg, pitch_deg, roll_deg)
    with np.errstate(divide="ignore"):
        t = np.where(rays[..., 2] < -1e-6, -height_m / rays[..., 2], np.inf)
    x = center_xy[0] + t * rays[..., 0]
    y = center_xy[1] + t * rays[..., 1]
    col = px_from_xy[0, 0] * x + px_from_xy[0, 2]
    row = px_from_xy[1, 1] * y + px_from_xy[1, 2]
    hit = np.isfinite(t)
    col, row = np.where(hit, col, -10).astype(np.float32), np.where(hit, row, -10).astype(np.float32)
    return cv2.remap(texture, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


@pytest.mark.parametrize(("heading_deg", "pitch_deg", "roll_deg"), [(0.0, -10.0, 0.0), (127.0, -6.0, 1.5)])
def test_bev_matches_overhead_at_the_true_pose_only(heading_deg, pitch_deg, roll_deg):
    texture, px_from_xy = _overhead(seed=1)
    K = np.array([[457.0, 0, 319.5], [0, 457.0, 239.5], [0, 0, 1]])
    center = (3.0, -2.0)
    image = _ground_image(texture, px_from_xy, center, heading_deg, pitch_deg, roll_deg, 1.6, K, (640, 480))
    grid = BevGrid(half_width_m=8.0, near_m=4.0, far_m=20.0, resolution_m=0.25)
    bev, mask = ground_to_bev(image, K, pitch_deg, roll_deg, 1.6, grid)
    assert mask.mean() > 0.5
    true = masked_ncc(bev, overhead_to_bev(texture, px_from_xy, center, heading_deg, grid), mask)
    moved = masked_ncc(bev, overhead_to_bev(texture, px_from_xy, (center[0] + 2.0, center[1]), heading_deg, grid), mask)
    turned = masked_ncc(bev, overhead_to_bev(texture, px_from_xy, center, heading_deg + 20.0, grid), mask)
    assert true > 0.99
    assert moved < 0.5 and turned < 0.5


def test_masked_ncc_is_one_for_affine_copies_and_nan_when_flat():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(20, 30))
    mask = np.ones_like(a, dtype=bool)
    assert masked_ncc(a, 3 * a + 7, mask) == pytest.approx(1.0)
    assert masked_ncc(a, -a, mask) == pytest.approx(-1.0)
    assert np.isnan(masked_ncc(a, np.zeros_like(a), mask))
    assert np.isnan(masked_ncc(a, a, np.zeros_like(mask)))


def test_horizon_rows_follow_pitch_and_roll():
    K = np.array([[457.0, 0, 319.5], [0, 457.0, 239.5], [0, 0, 1]])
    assert np.allclose(horizon_rows(K, 0.0, 0.0, 640), 239.5)
    assert np.allclose(horizon_rows(K, -6.0, 0.0, 640), 239.5 - 457.0 * np.tan(np.radians(6.0)))
    rolled = horizon_rows(K, 0.0, 5.0, 640)  # rolled clockwise (right side down): the horizon rises to the right
    assert rolled[-1] < rolled[0]
    assert np.degrees(np.arctan2(rolled[0] - rolled[-1], 639.0)) == pytest.approx(5.0, abs=0.01)
    # every pixel on the horizon looks level
    from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll

    R = cam_from_enu_from_heading_pitch_roll(0.0, -3.0, 2.0)
    u = np.arange(0, 640, 80.0)
    rays = np.linalg.inv(K) @ np.stack([u, horizon_rows(K, -3.0, 2.0, 640)[u.astype(int)], np.ones_like(u)])
    assert np.allclose((R.T @ rays)[2], 0.0, atol=1e-9)


def test_sfm_ground_rows_replace_the_colour_mask_in_their_columns_only():
    K = np.array([[457.0, 0, 319.5], [0, 457.0, 239.5], [0, 0, 1]])
    colour = np.zeros((480, 640), bool)
    colour[400:, :] = True
    rows = np.full(640, np.nan)
    rows[100:200] = 300.0  # a facade's foot at row 300
    rows[300:320] = 100.0  # a foot above the horizon (239.5): the horizon bounds the ground
    mask = with_ground_rows(colour, rows, K, 0.0, 0.0)
    assert mask[301:, 100:200].all() and not mask[:301, 100:200].any()
    assert mask[240:, 300:320].all() and not mask[:240, 300:320].any()
    outside = np.isnan(rows)
    assert np.array_equal(mask[:, outside], colour[:, outside])


@pytest.mark.parametrize("roll_deg", [0.0, 25.0])
def test_texture_anisotropy_is_positive_on_foreshortened_ground_and_near_zero_square_on(roll_deg):
    """The ground's texture seen from 1.6 m is squeezed across the horizon, the more so the farther it
    lies; the same texture square on (a facade faced head-on) is not. Rolled, the measure follows the
    horizon (rolled 25 deg, the far ground measures 3.75 across it, 1.65 across the image's rows)."""
    texture, px_from_xy = _overhead(seed=4)
    texture = np.clip(128.0 + 6.0 * (texture - texture.mean()), 0, 255)
    K = np.array([[457.0, 0, 319.5], [0, 457.0, 239.5], [0, 0, 1]])
    image = _ground_image(texture, px_from_xy, (0.0, 0.0), 30.0, -8.0, roll_deg, 1.6, K, (640, 480))
    bgr = cv2.cvtColor(image.astype(np.uint8), cv2.COLOR_GRAY2BGR)
    horizon = horizon_rows(K, -8.0, roll_deg, 640)
    slope = float(horizon[-1] - horizon[0]) / 639
    measure = cv2.resize(texture_anisotropy(bgr, slope, (160, 120)), (640, 480), interpolation=cv2.INTER_NEAREST)
    rows_below = np.arange(480)[:, None] - horizon[None, :]
    far, near = (rows_below > 15) & (rows_below < 75), rows_below > 200  # about 8-35 m and under 4 m away
    square_on = cv2.cvtColor(texture[:480, :640].astype(np.uint8), cv2.COLOR_GRAY2BGR)
    flat = texture_anisotropy(square_on, 0.0, (160, 120))
    print(f"roll {roll_deg}: anisotropy median far ground {np.median(measure[far]):.2f}, near "
          f"{np.median(measure[near]):.2f}, square on {np.median(flat):.2f}")  # fmt: skip
    assert np.median(measure[far]) > 2.5 and np.median(measure[near]) > 0.6
    assert abs(np.median(flat)) < 0.2


def test_excess_green_separates_grass_from_paving_at_any_brightness():
    grass, paving = np.array([[[60, 140, 50]]], float), np.array([[[150, 140, 130]]], float)
    for gain in (0.5, 1.0, 1.6):
        assert excess_green(gain * grass)[0, 0] > 0.4 and abs(excess_green(gain * paving)[0, 0]) < 0.05


def test_highpass_keeps_the_texture_and_ignores_what_the_mask_leaves_out():
    """A bright step plus fine texture: the high-pass keeps the texture; with a mask on one side of the step,
    the other side neither leaks in nor shows up (0 outside)."""
    rng = np.random.default_rng(3)
    fine = cv2.GaussianBlur(rng.standard_normal((200, 200)).astype(np.float32), (0, 0), 1.0)
    image = fine + np.where(np.arange(200)[None, :] < 100, 0.0, 10.0).astype(np.float32)
    mask = np.broadcast_to(np.arange(200)[None, :] < 100, image.shape)
    kept = highpass(image, 8.0, mask)
    assert np.all(kept[~mask] == 0.0)
    inside = mask & (np.arange(200)[:, None] > 30) & (np.arange(200)[:, None] < 170)
    assert np.corrcoef(kept[inside], fine[inside])[0, 1] > 0.9 and abs(kept[inside].mean()) < 0.05
    assert np.abs(highpass(image, 8.0)[:, 90:110]).max() > 2.0  # unmasked, the step itself is texture


def test_behind_facades_is_the_first_metres_of_ground_past_where_a_facade_cuts_it_off():
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    pitch_deg, height_m, depth_m = -10.0, 1.6, 4.0
    rows = np.arange(480)[:, None]
    horizon = horizon_rows(K, pitch_deg, 0.0, 640)
    ground = np.where(np.arange(640)[None, :] < 400, rows >= 330, rows > horizon[None, :] + 1)  # facade left only
    behind = behind_facades(ground, K, pitch_deg, 0.0, height_m, depth_m)
    assert not behind[:, 400:].any()  # ground up to the horizon: nothing stands there
    # the principal column, on its own: a row's ray falls at atan((v - cy) / f) - pitch below the horizon
    range_m = height_m / np.tan(np.arctan((np.arange(480) - 239.5) / 500.0) - np.radians(pitch_deg))
    below = np.arange(480) > 239.5 + 500.0 * np.tan(np.radians(pitch_deg))
    expected = below & (range_m > range_m[330]) & (range_m <= range_m[330] + depth_m)
    assert expected.sum() >= 50  # the facade stands 4.3 m away; rows 248-329 fall 4.4-8.3 m away
    np.testing.assert_array_equal(behind[:, 320], expected)
