"""The simulated backend emits the error distribution it is configured with."""

import json
import shutil

import cv2
import numpy as np
import pytest

from satsfm.cli import main
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.hypotheses import read_hypotheses
from satsfm.crossview.pipeline import run
from satsfm.crossview.simulated import SimulatedConfig
from satsfm.errors import SatsfmError
from satsfm.geo.angles import angle_diff_deg
from satsfm.geo.enu import LocalEnu
from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll
from satsfm.geo.raster import GeoRaster
from satsfm.io.submission import read_predictions
from satsfm.io.wriva import WrivaExtrinsics, WrivaMetadata, write_metadata
from tests.conftest import write_geotiff

N_IMAGES = 400


@pytest.fixture(scope="module")
def sim_site(tmp_path_factory):
    """400 tiny images with reference poses spread over a 300 m UTM raster (no pixels needed)."""
    root = tmp_path_factory.mktemp("sim") / "sim-site"
    (root / "ground").mkdir(parents=True)
    write_geotiff(root / "maxar" / "r.tif", np.zeros((1, 600, 600), np.uint8), crs="EPSG:32618",
                  origin_xy=(336000.0, 4336000.0), pixel_size=0.5)  # fmt: skip
    raster = GeoRaster(root / "maxar" / "r.tif")
    frame = LocalEnu(*raster.center_lat_lon)
    rng = np.random.default_rng(0)
    truth = {}
    for k in range(N_IMAGES):
        stem = f"img{k:03d}"
        cv2.imwrite(str(root / "ground" / f"{stem}.png"), np.zeros((4, 4, 3), np.uint8))
        e, n, h = rng.uniform(-120, 120), rng.uniform(-120, 120), rng.uniform(-180, 180)
        lat, lon, _ = frame.lla_from_enu([e, n, 0.0])
        ext = WrivaExtrinsics.from_cam_from_enu(
            float(lat), float(lon), 1.6, cam_from_enu_from_heading_pitch_roll(h, -5.0)
        )
        write_metadata(root / "reference" / f"{stem}.json", WrivaMetadata(f"{stem}.png", ext, None))
        truth[stem] = (float(lat), float(lon), h)
    return root, truth


def _errors(hyps, truth, rank=0):
    frame = hyps.frame
    out = {}
    for stem, im in hyps.images.items():
        h = im.hypotheses[rank]
        lat, lon, heading = truth[stem]
        e, n, _ = frame.enu_from_lla(lat, lon, 0.0)
        out[stem] = (h.east_m - e, h.north_m - n, float(angle_diff_deg(h.heading_deg, heading)), im.status)
    return out


def test_top1_errors_follow_the_noise_model(sim_site, tmp_path):
    root, truth = sim_site
    settings = {"outlier_rate": 0.3, "sigma_m": 3.0, "sigma_deg": 5.0, "topk_recall": 0.6}
    conf = CrossviewConfig(backend="simulated", top_k=5, seed=1, simulated=SimulatedConfig(**settings))
    hyps = run(root, tmp_path, conf)
    assert hyps.meta["simulation"] is True
    errors = _errors(hyps, truth)
    good = np.array([(de, dn, dh) for de, dn, dh, st in errors.values() if st == "simulated true"])
    rate = 1 - len(good) / N_IMAGES
    assert abs(rate - 0.3) < 3 * np.sqrt(0.3 * 0.7 / N_IMAGES)  # binomial, 3 sigma
    n = len(good)
    for column, sigma in ((0, 3.0), (1, 3.0), (2, 5.0)):
        s2 = (good[:, column] ** 2).mean()
        assert abs(good[:, column].mean()) < 4 * sigma / np.sqrt(n)
        assert abs(s2 / sigma**2 - 1) < 4 * np.sqrt(2 / n)  # chi-square, 4 sigma
    # outliers are spread over the raster, far from the truth
    outliers = np.array([np.hypot(de, dn) for de, dn, _, st in errors.values() if st == "simulated uniform-outlier"])
    assert np.median(outliers) > 60.0
    # the truth comes back at a lower rank for about topk_recall of the outliers
    lower_ranks = [_errors(hyps, truth, rank) for rank in range(1, 5)]
    missed = [stem for stem, err in errors.items() if err[3] != "simulated true"]
    recalled = [any(np.hypot(r[stem][0], r[stem][1]) < 15.0 for r in lower_ranks) for stem in missed]
    assert abs(np.mean(recalled) - 0.6) < 4 * np.sqrt(0.6 * 0.4 / len(missed))
    # scores rank the hypotheses
    assert all(np.all(np.diff([h.score for h in im.hypotheses]) <= 0) for im in hyps.images.values())


def test_doppelganger_outliers_form_one_coherent_wrong_place(sim_site, tmp_path):
    root, truth = sim_site
    settings = {"outlier_rate": 0.0, "doppel_rate": 0.5, "sigma_m": 0.0, "sigma_deg": 0.0}
    hyps = run(root, tmp_path, CrossviewConfig(backend="simulated", seed=2, simulated=SimulatedConfig(**settings)))
    frame = hyps.frame
    mids = []
    for stem, im in hyps.images.items():
        if im.status == "simulated doppelganger-outlier":
            lat, lon, heading = truth[stem]
            e, n, _ = frame.enu_from_lla(lat, lon, 0.0)
            top = im.hypotheses[0]
            mids.append(((top.east_m + e) / 2, (top.north_m + n) / 2))  # a 180 deg turn about one pivot
            assert abs(angle_diff_deg(top.heading_deg, heading + 180.0)) < 1e-6
    assert 150 < len(mids) < 250
    assert np.ptp(np.array(mids), axis=0).max() < 1e-3


def test_submission_and_resume(sim_site, tmp_path):
    root, _ = sim_site
    conf = CrossviewConfig(backend="simulated")
    run(root, tmp_path, conf)
    preds = read_predictions(tmp_path / "crossview" / "submission" / "sim-site")
    assert len(preds) == N_IMAGES
    assert all(p.status.startswith("crossview-simulated simulated") for p in preds.values())
    path = tmp_path / "crossview" / "hypotheses.json"
    mtime = path.stat().st_mtime_ns
    again = run(root, tmp_path, conf)
    assert path.stat().st_mtime_ns == mtime and len(again.images) == N_IMAGES
    assert read_hypotheses(path).frame == again.frame
    # hypotheses made with another default (an older version's) are made anew, not reused
    config = tmp_path / "crossview" / "config.json"
    settings = json.loads(config.read_text())
    assert settings["backend"]["sigma_m"] == 3.0 and settings["backend"]["top_k"] == 5
    settings["backend"]["sigma_m"] = 2.0
    config.write_text(json.dumps(settings))
    run(root, tmp_path, conf)
    assert path.stat().st_mtime_ns != mtime and json.loads(config.read_text())["backend"]["sigma_m"] == 3.0


def test_hypotheses_of_another_run_folder_are_reused_only_with_the_same_settings(sim_site, tmp_path):
    root, _ = sim_site
    conf = CrossviewConfig(backend="simulated")
    first = run(root, tmp_path / "first", conf)
    again = run(root, tmp_path / "second", conf, reuse_from=tmp_path / "first")
    copied = tmp_path / "second" / "crossview"
    assert again.images == first.images
    assert (copied / "config.json").read_text() == (tmp_path / "first" / "crossview" / "config.json").read_text()
    assert len(read_predictions(copied / "submission" / "sim-site")) == N_IMAGES
    other = run(root, tmp_path / "third", CrossviewConfig(backend="simulated", seed=1), reuse_from=tmp_path / "first")
    assert other.images != first.images


def test_bad_input(sim_site, tmp_path, capsys):
    root, _ = sim_site
    with pytest.raises(SatsfmError, match="unknown cross-view backend 'magic'"):
        run(root, tmp_path, CrossviewConfig(backend="magic"))
    with pytest.raises(SatsfmError, match="needs sigmas >= 0"):
        run(root, tmp_path, CrossviewConfig(backend="simulated", simulated=SimulatedConfig(sigma_m=-3.0)))
    with pytest.raises(SatsfmError, match="rates must be"):
        run(root, tmp_path, CrossviewConfig(backend="simulated", simulated=SimulatedConfig(outlier_rate=1.5)))
    bare = tmp_path / "bare"
    (bare / "ground").mkdir(parents=True)
    cv2.imwrite(str(bare / "ground" / "a.png"), np.zeros((4, 4, 3), np.uint8))
    assert main(["crossview", str(bare), "--out", str(tmp_path / "o"), "--backend", "simulated"]) == 2
    assert "has no satellite raster" in capsys.readouterr().err
    (bare / "maxar").mkdir()
    shutil.copy(root / "maxar" / "r.tif", bare / "maxar" / "r.tif")
    with pytest.raises(SatsfmError, match="needs reference metadata"):
        run(bare, tmp_path / "o", CrossviewConfig(backend="simulated"))
    # a raster that holds no valid pixel (transparent everywhere): refused from the raster alone
    (bare / "maxar" / "r.tif").unlink()
    write_geotiff(bare / "maxar" / "empty.tif", np.zeros((4, 60, 60), np.uint8), crs="EPSG:32618",
                  origin_xy=(336000.0, 4336000.0), pixel_size=0.5,
                  colorinterp=("red", "green", "blue", "alpha"))  # fmt: skip
    with pytest.raises(SatsfmError, match="holds no valid pixel"):
        run(bare, tmp_path / "o", CrossviewConfig(backend="simulated"))
