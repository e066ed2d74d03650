import json

import numpy as np
import pyproj
import pytest

from satsfm.evaluation.cvgl import score_predictions, score_site
from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll
from satsfm.io.submission import Prediction, write_prediction
from satsfm.io.wriva import WrivaExtrinsics
from tests.conftest import write_site

GEOD = pyproj.Geod(ellps="WGS84")
LAT0, LON0 = 39.1623696, -76.8923970


def _reference(i: int, heading_deg: float = 0.0, pitch_deg: float = 0.0) -> WrivaExtrinsics:
    lon, lat, _ = GEOD.fwd(LON0, LAT0, 60.0, 20.0 * i)  # images 20 m apart along a line
    R = cam_from_enu_from_heading_pitch_roll(heading_deg, pitch_deg)
    return WrivaExtrinsics.from_cam_from_enu(lat, lon, 30.0, R)


def _offset(ref: WrivaExtrinsics, distance_m: float, azimuth_deg: float, stem: str, **kw) -> Prediction:
    lon, lat, _ = GEOD.fwd(ref.lon_deg, ref.lat_deg, azimuth_deg, distance_m)
    return Prediction(stem, lat, lon, kw.get("heading"), kw.get("pitch"))


class TestScorePredictions:
    def test_hand_computed_percentiles_with_a_missing_image(self):
        refs = {f"img{i:02d}": _reference(i) for i in range(11)}
        # Errors 1..10 m in varied directions; img10 has no prediction.
        preds = {s: _offset(refs[s], float(i + 1), 37.0 * i, s) for i, s in enumerate(sorted(refs)[:10])}
        score = score_predictions("WRIVA-CVGL-DEV-001", refs, preds)
        assert (score.n_reference, score.n_scored, score.missing) == (11, 10, ("img10",))
        errors = [s.error_m for s in score.per_image[:10]]
        np.testing.assert_allclose(errors, np.arange(1.0, 11.0), atol=1e-4)  # chord vs geodesic: < 0.1 mm
        # np.percentile of 1..10 (linear): P90 at index 8.1 -> 9.1; median 5.5.
        assert score.p90_error_m == pytest.approx(9.1, abs=1e-4)
        assert score.median_error_m == pytest.approx(5.5, abs=1e-4)
        assert score.fraction_within_5m == pytest.approx(5 / 11)  # the missing image counts as a miss
        assert score.n_heading_scored == 0 and score.p90_heading_error_deg is None
        assert score.scorer_key == "dev-001-geo-rmse-se90"
        assert json.loads(json.dumps(score.to_dict()))["missing"] == ["img10"]

    def test_altitude_is_ignored(self):
        ref = _reference(0)
        pred = Prediction("a", ref.lat_deg, ref.lon_deg, 0.0, 0.0)
        assert score_predictions("s", {"a": ref}, {"a": pred}).p90_error_m == pytest.approx(0.0, abs=1e-9)

    def test_headings_across_the_antimeridian_of_angles(self):
        refs = {"a": _reference(0, 179.0), "b": _reference(1, -178.0, 5.0), "c": _reference(2, 10.0)}
        preds = {
            "a": _offset(refs["a"], 0.0, 0.0, "a", heading=-179.0, pitch=0.0),  # 2 deg across +-180
            "b": _offset(refs["b"], 0.0, 0.0, "b", heading=178.0, pitch=2.0),  # yaw 4, pitch 3 -> 5
            "c": _offset(refs["c"], 0.0, 0.0, "c"),  # no heading: position scored, heading not
        }
        score = score_predictions("s", refs, preds)
        heading_errors = [s.heading_error_deg for s in score.per_image]
        assert heading_errors[0] == pytest.approx(2.0, abs=1e-9)
        assert heading_errors[1] == pytest.approx(5.0, abs=1e-9)
        assert heading_errors[2] is None
        assert score.n_heading_scored == 2
        assert score.median_heading_error_deg == pytest.approx(3.5, abs=1e-9)
        assert score.p90_heading_error_deg == pytest.approx(4.7, abs=1e-9)

    def test_scorer_convention_is_applied_to_the_reference_too(self):
        ref = _reference(0, 35.0)
        pred = Prediction("a", ref.lat_deg, ref.lon_deg, 35.0 - 1.1937, 0.0)  # heading + gamma (-1.19 deg here)
        assert score_predictions("s", {"a": ref}, {"a": pred}).p90_heading_error_deg == pytest.approx(1.19, abs=0.01)
        scored = score_predictions("s", {"a": ref}, {"a": pred}, heading_convention="scorer")
        assert scored.p90_heading_error_deg == pytest.approx(0.0, abs=0.01)

    def test_no_references(self):
        with pytest.raises(ValueError, match="no reference"):
            score_predictions("s", {}, {})


def test_score_site_reads_folders(tmp_path):
    refs = {f"img{i}": _reference(i, 20.0 * i) for i in range(4)}
    metas = {s: {"extrinsics": {"lat": r.lat_deg, "lon": r.lon_deg, "omega": r.omega_deg, "phi": r.phi_deg,
                                "kappa": r.kappa_deg}} for s, r in refs.items()}  # fmt: skip
    metas["nopos"] = {"fname": "nopos.png"}
    site = write_site(tmp_path / "site", metas)
    sub = tmp_path / "submission"
    for i, (stem, ref) in enumerate(refs.items()):
        if i < 3:
            write_prediction(sub / "site", _offset(ref, 2.0 * i, 0.0, stem, heading=20.0 * i, pitch=0.0))
    write_prediction(sub / "site", Prediction("stranger", 0.0, 0.0, 0.0, 0.0))
    score = score_site(site, sub)  # a submission root holding site/
    assert (score.n_reference, score.n_scored, score.missing) == (4, 3, ("img3",))
    assert score.median_error_m == pytest.approx(2.0, abs=1e-4)
    assert score.p90_heading_error_deg == pytest.approx(0.0, abs=1e-6)
    assert score_site(site, sub / "site").n_scored == 3
