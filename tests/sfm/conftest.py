"""Ground-truth helpers for the SfM tests."""

from pathlib import Path

import numpy as np
import pycolmap

from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll
from satsfm.geo.similarity import fit_similarity
from satsfm.sfm.submodel import Submodel


def centre_errors(submodel: Submodel, record: dict) -> tuple[np.ndarray, float, float]:
    """Camera-centre errors (m) after a similarity fit to the generator's ground truth, the up-direction
    error (deg) and the fitted scale. The true up comes from the camera rotations (the rotation that best
    takes the model's onto the true ones): the centres of a straight walk leave the roll about it free."""
    rec = pycolmap.Reconstruction(submodel.path)
    ids = rec.reg_image_ids()
    centres = np.array([rec.image(i).projection_center() for i in ids])
    images = [record["images"][Path(rec.image(i).name).stem] for i in ids]
    truth = np.array([im["center_grid_m"] for im in images])
    sim = fit_similarity(centres, truth)
    errors = np.linalg.norm(sim.apply(centres) - truth, axis=1)
    grid_from_model = sum(
        cam_from_enu_from_heading_pitch_roll(im["heading_grid_deg"], im["pitch_deg"], im["roll_deg"]).T
        @ rec.image(i).cam_from_world().rotation.matrix()
        for i, im in zip(ids, images, strict=True)
    )
    u, _, vt = np.linalg.svd(grid_from_model)
    true_up = (u @ vt).T @ np.array([0.0, 0.0, 1.0])
    up_error_deg = float(np.degrees(np.arccos(np.clip(submodel.up_model @ true_up, -1.0, 1.0))))
    return errors, up_error_deg, sim.scale
