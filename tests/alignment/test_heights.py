"""The camera-height check of a part's scale: SfM's heights above the ground, and a scale they refuse."""

import json

import numpy as np
import pycolmap

from satsfm.alignment.heights import HeightConfig, camera_heights_level, levelled_points, measured_heights_m
from satsfm.alignment.split import align_with_splits
from satsfm.consensus.kde import Hypotheses
from satsfm.geo.angles import wrap_deg
from satsfm.geo.enu import LocalEnu
from satsfm.geo.similarity import Similarity, fit_similarity
from satsfm.io.site import load_site
from satsfm.sfm.submodel import read_submodels

TRUTH = Similarity.from_yaw(2.0, 30.0, np.array([50.0, 20.0]))


def _coherent_walk(rng, n=30):
    """A levelled walk (80 m at ``TRUTH``'s 2 m per model unit) and hypotheses that agree on ``TRUTH`` within
    1 m and 3 deg."""
    s = np.linspace(0, 1, n)
    q = np.stack([40 * s, 6 * np.sin(4 * s)], -1)
    yaw = rng.uniform(-180, 180, n)
    en = TRUTH.apply(q)[:, None, :] + rng.normal(0, 1.0, (n, 1, 2))
    hd = wrap_deg(TRUTH.heading_deg(yaw)[:, None] + rng.normal(0, 3.0, (n, 1)))
    return q, yaw, Hypotheses(en, hd)


def test_a_scale_that_puts_the_cameras_on_the_ground_or_on_a_roof_is_unreliable():
    """The hypotheses agree on 2 m per unit. Cameras 0.75 units above the ground stand 1.5 m up: aligned.
    At 0.05 units (0.1 m) or 5 units (10 m) the same consensus is refused, and the reason says so; with no
    height known it stands."""
    rng = np.random.default_rng(3)
    q, yaw, hyps = _coherent_walk(rng)
    for units, reliable in ((0.75, True), (0.05, False), (5.0, False), (np.nan, True)):
        heights = np.full(len(q), units)
        heights[::7] = np.nan  # a camera that sees too few points has no height
        (part,) = align_with_splits(q, yaw, hyps, heights_level=heights)
        print(f"heights {units} units: {part.reason}")
        assert (part.reason == "ok") is reliable
        assert part.similarity is not None and abs(part.similarity.scale - 2.0) < 0.05
        if not reliable:
            assert f"cameras {part.similarity.scale * units:.2f} m above the ground" in part.reason


def test_sfm_heights_at_the_true_scale_stand_near_the_devices(campus_walk, walk_run):
    """The campus walk's model at the scale a similarity to the true positions gives: its cameras' median
    height above the ground within 0.6 m of the devices' median height, inside the check's range."""
    _, out = walk_run
    sub = read_submodels(out)[0]
    refs = load_site(campus_walk).reference_extrinsics()
    stems = [im.name.rsplit(".", 1)[0] for im in sub.images]
    frame = LocalEnu.from_mean([refs[s].lat_deg for s in stems], [refs[s].lon_deg for s in stems])
    true_en = np.array([frame.enu_from_lla(refs[s].lat_deg, refs[s].lon_deg)[:2] for s in stems])
    scale = fit_similarity(np.array([im.xy for im in sub.images]), true_en).scale
    conf = HeightConfig()
    rec = pycolmap.Reconstruction(sub.path)
    heights = camera_heights_level(sub, rec, levelled_points(sub, rec, conf), conf)
    ground_alt_m = json.loads((campus_walk / "site.json").read_text())["ground_alt_m"]
    device_m = float(np.median([refs[s].alt_m - ground_alt_m for s in stems]))
    height_m = scale * float(np.nanmedian(heights))
    print(f"{np.isfinite(heights).sum()} of {len(heights)} cameras with a height: median {height_m:.2f} m at the "
          f"true scale {scale:.3f}, the devices {device_m:.2f} m")  # fmt: skip
    assert np.isfinite(heights).sum() >= len(heights) - 2
    assert abs(height_m - device_m) <= 0.6
    assert conf.min_m < height_m < conf.max_m


def test_measured_heights_stand_over_the_low_edge_of_the_points_around_them():
    """A street 200 m long at 2 m per model unit, its facades' points from the ground (levelled z -0.8) to
    6 m up, 0.3% of them strays 3 m under it; cameras held 1.35-1.85 m up measure within 5 cm of it. A camera
    with no points within 30 m, and one whose points start 1.5 m up (no ground triangulated there: it would
    read 0.1 m, under the hand-held band), keep the matcher's prior (NaN)."""
    rng = np.random.default_rng(8)
    scale, ground = 2.0, -0.8
    x = rng.uniform(0, 100, 6000)
    side = np.where(rng.uniform(size=6000) < 0.5, -4.0, 4.0)
    z = ground + rng.uniform(0, 3.0, 6000)
    z[x > 80] += 0.75  # the street's last 40 m: nothing triangulated below 1.5 m
    z[rng.uniform(size=6000) < 0.003] = ground - 1.5
    points = np.column_stack([x, side, z])
    held_m = np.array([1.35, 1.6, 1.85, 1.6, 1.6])
    xy = np.array([[10.0, 0.0], [40.0, 0.0], [60.0, 1.0], [300.0, 0.0], [95.0, 0.0]])
    heights = measured_heights_m(xy, ground + held_m / scale, points, scale, HeightConfig())
    print(f"measured {np.round(heights, 3)} m against {held_m} m")
    assert np.all(np.abs(heights[:3] - held_m[:3]) < 0.05)
    assert np.isnan(heights[3:]).all()
