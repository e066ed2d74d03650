"""Synthetic sites and ground-truth helpers for the SfM tests."""

from pathlib import Path

import numpy as np
import pycolmap
import pytest

from satsfm import sfm
from satsfm.geo.similarity import fit_similarity
from satsfm.sfm.submodel import Submodel


def centre_errors(submodel: Submodel, record: dict) -> tuple[np.ndarray, float, float]:
    """Camera-centre errors (m) after a similarity fit to the generator's ground truth, the up-direction
    error (deg) and the fitted scale."""
    rec = pycolmap.Reconstruction(submodel.path)
    ids = rec.reg_image_ids()
    centres = np.array([rec.image(i).projection_center() for i in ids])
    truth = np.array([record["images"][Path(rec.image(i).name).stem]["center_grid_m"] for i in ids])
    sim = fit_similarity(centres, truth)
    errors = np.linalg.norm(sim.apply(centres) - truth, axis=1)
    true_up = sim.rotation.T @ np.array([0.0, 0.0, 1.0])
    up_error_deg = float(np.degrees(np.arccos(np.clip(submodel.up_model @ true_up, -1.0, 1.0))))
    return errors, up_error_deg, sim.scale


@pytest.fixture(scope="session")
def walk_run(campus_walk, tmp_path_factory):
    """``sfm.run`` on the campus walk (8 retrieval neighbours), once for every SfM test: result and run folder."""
    out = tmp_path_factory.mktemp("walk-run")
    return sfm.run(campus_walk, out, sfm.SfmConfig(num_neighbors=8)), out
