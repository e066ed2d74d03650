import json

import numpy as np
import pytest

from satsfm.errors import SatsfmError
from satsfm.geo.angles import angle_diff_deg
from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll, cam_from_enu_from_opk
from satsfm.geo.utm import meridian_convergence_deg, utm_crs_for
from satsfm.io.submission import Prediction, prediction_from_pose, read_prediction, read_predictions, write_prediction

LAT, LON = 39.1623696, -76.8923970


@pytest.mark.parametrize(("heading", "pitch"), [(35.0, -3.0), (179.9, 10.0), (-179.9, -45.0), (180.0, 0.0)])
def test_written_heading_and_pitch_are_the_optical_axis(tmp_path, heading, pitch):
    R = cam_from_enu_from_heading_pitch_roll(heading, pitch, roll_deg=4.0)
    pred = prediction_from_pose("img", LAT, LON, R, confidence=0.8, status="aligned")
    data = json.loads(write_prediction(tmp_path, pred).read_text())
    assert set(data) == {"lat", "lon", "heading", "pitch", "confidence", "status"}
    assert -180.0 <= data["heading"] < 180.0
    assert angle_diff_deg(data["heading"], heading) == pytest.approx(0.0, abs=1e-9)
    assert data["pitch"] == pytest.approx(pitch, abs=1e-9)
    assert (data["lat"], data["lon"]) == (LAT, LON)  # full float64 precision


def test_heading_and_pitch_from_opk_with_zero_kappa():
    """With kappa = 0 the optical axis -M[:, 2] is (-sin phi, sin omega cos phi, -cos omega cos phi)."""
    omega, phi = np.radians([80.0, -35.0])
    pred = prediction_from_pose("img", LAT, LON, cam_from_enu_from_opk(80.0, -35.0, 0.0), confidence=1.0, status="x")
    assert pred.pitch_deg == pytest.approx(np.degrees(np.arcsin(-np.cos(omega) * np.cos(phi))), abs=1e-9)
    assert pred.heading_deg == pytest.approx(
        np.degrees(np.arctan2(-np.sin(phi), np.sin(omega) * np.cos(phi))), abs=1e-9
    )
    level = prediction_from_pose("img", LAT, LON, cam_from_enu_from_opk(80.0, 0.0, 0.0), confidence=1.0, status="x")
    assert level.pitch_deg == pytest.approx(-10.0, abs=1e-9)  # phi = 0: pitch = omega - 90


def test_scorer_convention_adds_the_meridian_convergence():
    R = cam_from_enu_from_heading_pitch_roll(35.0, 0.0)
    true = prediction_from_pose("a", LAT, LON, R, confidence=1.0, status="x")
    scorer = prediction_from_pose("a", LAT, LON, R, confidence=1.0, status="x", heading_convention="scorer")
    gamma = meridian_convergence_deg(utm_crs_for(LAT, LON), LAT, LON)
    assert gamma == pytest.approx(-1.19, abs=0.01)
    assert scorer.heading_deg - true.heading_deg == pytest.approx(gamma, abs=1e-9)


def test_read_back_and_tolerate_foreign_files(tmp_path):
    write_prediction(tmp_path, Prediction("b", 1.0, 2.0, -10.0, 3.0, 0.5, "crossview"))
    (tmp_path / "a.json").write_text(json.dumps({"lat": 1.5, "lon": 2.5}))
    preds = read_predictions(tmp_path)
    assert list(preds) == ["a", "b"]
    assert preds["a"] == Prediction("a", 1.5, 2.5, None, None)
    assert preds["b"] == Prediction("b", 1.0, 2.0, -10.0, 3.0, 0.5, "crossview")


def test_bad_predictions(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps({"lat": 1.5}))
    with pytest.raises(SatsfmError, match="lacks lon"):
        read_prediction(tmp_path / "a.json")
    with pytest.raises(SatsfmError, match="prediction folder not found"):
        read_predictions(tmp_path / "missing")
    with pytest.raises(ValueError, match="heading and pitch"):
        write_prediction(tmp_path, Prediction("c", 1.0, 2.0, None, None))
