"""Where each image's ground ends, from the SfM points it observes, against the renderer's ground."""

import cv2
import numpy as np

from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll
from satsfm.sfm.ground import ground_rows_of_submodels
from satsfm.sfm.submodel import intrinsics_of_submodels
from satsfm.synthetic.devices import camera_of_image
from satsfm.synthetic.generate import GROUND_SUN, load_site_record, make_scene
from satsfm.synthetic.render import INSTANCE_GROUND, Renderer


def test_facade_feet_bound_the_ground_from_above(campus_walk, walk_run):
    """Below the bound every column sees ground (facades stop there) and most of the ground lies below it."""
    record, conf = load_site_record(campus_walk)
    renderer = Renderer(make_scene(conf), GROUND_SUN)
    rows_by_stem = ground_rows_of_submodels(walk_run[0].submodels)
    assert set(rows_by_stem) == {im.name[:-4] for sub in walk_run[0].submodels for im in sub.images}
    precision, recall, covered = [], [], []
    sfm_cameras = intrinsics_of_submodels(walk_run[0].submodels)
    for stem, bound in rows_by_stem.items():
        im = record["images"][stem]
        R = cam_from_enu_from_heading_pitch_roll(im["heading_grid_deg"], im["pitch_deg"], im["roll_deg"])
        camera = camera_of_image(record, stem)
        rendered = renderer.render(camera, R, np.array(im["center_grid_m"])).instance == INSTANCE_GROUND
        # the rows are of the image undistorted by SfM's camera, as the cross-view matcher undistorts it
        k = sfm_cameras[stem]
        truth = cv2.undistort(rendered.astype(np.uint8), k.camera_matrix, k.opencv_distortion()) > 0
        known = np.isfinite(bound)
        if not known.any():
            continue
        below = np.arange(camera.height)[:, None] > np.where(known, bound, camera.height)[None, :]
        precision.append((below & truth).sum() / max(below.sum(), 1))
        recall.append((below & truth)[:, known].sum() / max(truth[:, known].sum(), 1))
        covered.append(known.mean())
    print(f"precision median {np.median(precision):.3f} (min {np.min(precision):.3f}), recall median "
          f"{np.median(recall):.3f}, columns with evidence median {np.median(covered):.2f}")  # fmt: skip
    # the walk is straight and its devices are held 0.5 m apart in height: its up is about 1 deg off, and
    # the feet of far facades land a little above their true rows (0.95 median)
    assert np.median(precision) >= 0.93 and np.min(precision) >= 0.7
    assert np.median(recall) >= 0.9
    assert np.median(covered) >= 0.5
