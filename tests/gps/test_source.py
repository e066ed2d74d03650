"""The gps hypothesis source: uncertainties, images without a fix, pooling, and a whole run on a site
without satellite rasters."""

import json
import shutil

import numpy as np
import pytest

from satsfm.alignment.pipeline import run as align_run
from satsfm.alignment.poses import hypothesis_arrays
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.hypotheses import Hypothesis, HypothesisSet, ImageHypotheses
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.errors import SatsfmError
from satsfm.evaluation.report import write_report
from satsfm.geo.enu import LocalEnu
from satsfm.gps.exif import GpsFix, with_fix
from satsfm.gps.source import GpsConfig, gps_hypotheses, pooled, sigma_m
from satsfm.io.submission import read_predictions
from satsfm.run import priors_from_hypotheses
from satsfm.sfm.submodel import read_submodels

FRAME = LocalEnu(55.7, 13.2, 40.0)


@pytest.mark.parametrize("backend", ["gps", "classical+gps", "learned+gps"])
def test_gps_pools_with_any_one_cross_view_backend(backend):
    conf = CrossviewConfig(backend=backend).validated()
    assert conf.with_gps and conf.satellite_backend == (None if backend == "gps" else backend.split("+")[0])


@pytest.mark.parametrize("backend", ["gps+gps", "classical+learned", "classical+gps+x", "satellite"])
def test_other_backend_names_are_refused_in_one_line(backend):
    with pytest.raises(SatsfmError, match=f"unknown cross-view backend '{backend.replace('+', '[+]')}'"):
        CrossviewConfig(backend=backend).validated()


def test_the_stated_uncertainty_comes_from_the_positioning_error_then_the_dop_then_the_default():
    conf = GpsConfig(default_sigma_m=15.0, dop_sigma_m=1.5)
    assert sigma_m(GpsFix(1, 2, h_error_m=3.0, dop=10.0), conf) == (3.0, "GPSHPositioningError")
    assert sigma_m(GpsFix(1, 2, dop=4.0), conf) == (6.0, "GPSDOP")
    assert sigma_m(GpsFix(1, 2), conf) == (15.0, "default")


def test_an_image_without_a_fix_gets_no_gps_hypothesis_and_casts_no_vote():
    lat, lon, _ = FRAME.lla_from_enu([30.0, -40.0, 0.0])
    fixes = {"a": GpsFix(float(lat), float(lon), dop=5.0)}
    images = gps_hypotheses(["a", "b"], fixes, {"a": "EXIF GPS", "b": "no GPS position in its EXIF"}, FRAME,
                            GpsConfig())  # fmt: skip
    a, b = images["a"].hypotheses[0], images["b"].hypotheses[0]
    assert (a.east_m, a.north_m) == pytest.approx((30.0, -40.0), abs=1e-6)
    assert a.heading_deg is None and a.sigma_m == 5.0 and a.backend == "gps"
    assert images["a"].confidence == pytest.approx(1 - np.exp(-0.5))  # within 5 m at 5 m per axis
    assert b.backend == "fallback" and images["b"].status.startswith("fallback: no GPS") and images["b"].confidence == 0
    arrays = hypothesis_arrays(HypothesisSet("s", FRAME, "gps", images), ["a", "b"])
    assert np.isfinite(arrays.east_north_m[0, 0]).all() and np.isnan(arrays.heading_deg[0, 0])
    assert np.isnan(arrays.east_north_m[1]).all()  # no vote, not a position at the origin


def test_pooled_fixes_follow_the_cross_view_hypotheses_and_lead_where_those_are_a_fallback():
    def xv(stem, status):
        return ImageHypotheses(stem, tuple(Hypothesis(float(k), 0.0, 0.0, 0.0, 10.0, 1.0, "c", "classical")
                                           for k in range(3)), 0.0, status, 0.6)  # fmt: skip

    fixes = {"a": GpsFix(55.7, 13.2, dop=8.0), "b": GpsFix(55.7, 13.2, dop=8.0)}
    gps = gps_hypotheses(["a", "b", "c"], fixes, {"a": "EXIF GPS", "b": "EXIF GPS", "c": "none"}, FRAME, GpsConfig())
    out = pooled({"a": xv("a", "ok"), "b": xv("b", "fallback: image unreadable"), "c": xv("c", "ok")}, gps)
    assert [h.backend for h in out["a"].hypotheses] == ["classical"] * 3 + ["gps"] and out["a"].confidence == 0.6
    assert out["b"].hypotheses[0].backend == "gps" and out["b"].status.startswith("gps:")
    assert [h.backend for h in out["c"].hypotheses] == ["classical"] * 3
    ranks = hypothesis_arrays(HypothesisSet("s", FRAME, "classical+gps", out), ["a"]).ranks
    assert ranks[0].tolist() == [0, 1, 2, 0]  # each source ranked on its own


def test_a_gps_run_places_a_walk_on_a_site_without_rasters(campus_walk, walk_run, tmp_path):
    """The campus walk's photos with a fix of 3 m per axis (two of them 80 m off), the rasters taken
    away: SfM's submodel aligned to the fixes lands within 2 m of the truth in the median, every image
    submitted; a site with neither rasters nor fixes is a one-line error."""
    _, sfm_out = walk_run
    site = tmp_path / "walk"
    (site / "ground").mkdir(parents=True)
    truth = {}
    rng = np.random.default_rng(5)
    for k, path in enumerate(sorted((campus_walk / "ground").glob("*.jpg"))):
        ref = json.loads((campus_walk / "reference" / f"{path.stem}.json").read_text())["extrinsics"]
        truth[path.stem] = (ref["lat"], ref["lon"])
        east, north = rng.normal(0, 3.0, 2) + (80.0 if k in (3, 9) else 0.0)
        lat, lon, _ = LocalEnu(ref["lat"], ref["lon"]).lla_from_enu([east, north, 0.0])
        (site / "ground" / path.name).write_bytes(with_fix(path.read_bytes(), GpsFix(float(lat), float(lon), dop=3.0)))
    out = tmp_path / "out"
    shutil.copytree(sfm_out / "sfm", out / "sfm")
    hyps = crossview_run(site, out, CrossviewConfig(backend="gps"), submodels=read_submodels(out))
    assert len(hyps.images) == 14
    poses = align_run(out)
    preds = read_predictions(out / "submission" / "walk")
    errors = []
    for stem, pred in preds.items():
        east, north, _ = LocalEnu(*truth[stem]).enu_from_lla(pred.lat_deg, pred.lon_deg, 0.0)
        errors.append(float(np.hypot(east, north)))
    aligned = [p for p in poses.values() if p.status == "aligned"]
    print(f"gps walk: {len(aligned)} aligned, median {np.median(errors):.2f} m, max {max(errors):.1f} m")
    assert len(preds) == 14 and len(aligned) >= 10 and np.median(errors) <= 2.0
    assert len(read_predictions(out / "baseline" / "submission" / "walk")) == 14
    assert "a blank canvas (the site has no satellite raster)" in write_report(out, site).read_text()

    empty = tmp_path / "empty"
    (empty / "ground").mkdir(parents=True)
    shutil.copy(next((campus_walk / "ground").glob("*.jpg")), empty / "ground" / "a.jpg")
    with pytest.raises(SatsfmError, match="no image has an EXIF GPS fix"):
        crossview_run(empty, tmp_path / "out-empty", CrossviewConfig(backend="gps"))


def test_sfm_priors_take_the_headed_hypothesis_a_fix_backs():
    def h(east, heading, backend="classical", sigma=0.0):
        return Hypothesis(east, 0.0, 0.0, 0.0, heading, 1.0, "c", backend, sigma)

    images = {
        "backed": ImageHypotheses("backed", (h(100.0, 10.0), h(3.0, 20.0), h(5.0, 30.0), h(0.0, None, "gps", 8.0))),
        "top-backed": ImageHypotheses("top-backed", (h(1.0, 10.0), h(3.0, 20.0), h(0.0, None, "gps", 8.0))),
        "unbacked": ImageHypotheses("unbacked", (h(100.0, 10.0), h(200.0, 20.0), h(0.0, None, "gps", 8.0))),
        "fix only": ImageHypotheses("fix only", (h(0.0, None, "gps", 8.0),)),
        "unreadable": ImageHypotheses("unreadable", (h(0.0, 0.0, "fallback"),)),
    }
    priors = priors_from_hypotheses(HypothesisSet("s", FRAME, "classical+gps", images), 15.0, 3.0)
    assert (priors["backed"].east_m, priors["backed"].heading_deg) == (3.0, 20.0)
    assert priors["top-backed"].east_m == 1.0 and priors["unbacked"].east_m == 100.0
    assert "fix only" not in priors and "unreadable" not in priors
