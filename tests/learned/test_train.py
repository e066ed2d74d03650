"""Training on posed sites (tiny: few images, one or two epochs), the trained models as backends (``learned``)
and beside the classical matcher, their scores calibrated (``ensemble``)."""

import csv
import dataclasses
import json
import math
import shutil
import subprocess
import sys
import time

import pytest

from satsfm.cli import main
from satsfm.crossview.calibration import OWN_GRAVITY, SFM_GRAVITY, read_calibration
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.hypotheses import read_hypotheses
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.errors import SatsfmError
from satsfm.learned.backend import weights_of
from satsfm.learned.config import LearnedConfig, TrainConfig
from satsfm.learned.train import train
from satsfm.settings import to_toml
from satsfm.sfm.submodel import gravity_by_submodel

TINY = dataclasses.replace(TrainConfig(), epochs=1, batch_size=2, max_images_per_site=4, crop_m=48.0,
                           crop_jitter_m=8.0, model=dataclasses.replace(TrainConfig().model, feature_dim=8,
                                                                        headings=8))  # fmt: skip


@pytest.fixture(scope="module")
def trained(campus_walk, one_camera_walk, tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "run"
    train("retrieval", [campus_walk, one_camera_walk], out, TINY)
    return out


def test_a_run_folder_holds_weights_config_metrics_and_curves(trained, campus_walk, one_camera_walk):
    record = json.loads((trained / "config.json").read_text())
    assert record["train"]["model"]["feature_dim"] == 8 and len(record["val_sites"]) == 1
    assert sorted(record["train_sites"] + record["val_sites"]) == sorted(map(str, (campus_walk, one_camera_walk)))
    with (trained / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["epoch"] for r in rows] == ["1"] and rows[0]["steps"] == "2" and float(rows[0]["train_loss"]) > 0
    assert (trained / "model.safetensors").stat().st_size > 100_000 and (trained / "curves.png").stat().st_size > 0


def test_same_seed_same_weights(trained, campus_walk, one_camera_walk, tmp_path):
    again = tmp_path / "again"
    train("retrieval", [campus_walk, one_camera_walk], again, TINY)
    assert (again / "model.safetensors").read_bytes() == (trained / "model.safetensors").read_bytes()


def test_a_run_killed_after_its_first_epoch_resumes_to_the_uninterrupted_weights(campus_walk, one_camera_walk,
                                                                                  tmp_path):  # fmt: skip
    conf = dataclasses.replace(TINY, epochs=2, max_images_per_site=12)
    straight = tmp_path / "straight"
    train("retrieval", [campus_walk, one_camera_walk], straight, conf)
    (tmp_path / "conf.toml").write_text(to_toml(conf))
    command = [sys.executable, "-m", "satsfm", "train", "retrieval", "--sites", str(campus_walk), str(one_camera_walk),
               "--out", str(tmp_path / "killed"), "--config", str(tmp_path / "conf.toml")]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = tmp_path / "killed" / "metrics.csv"
    while process.poll() is None and not (metrics.exists() and metrics.read_text().count("\n") >= 2):
        time.sleep(0.02)
    process.kill()
    process.wait()
    assert metrics.read_text().count("\n") == 2, "the run ended before it could be killed in its second epoch"
    assert main(command[3:] + ["--resume"]) == 0
    assert (tmp_path / "killed" / "model.safetensors").read_bytes() == (straight / "model.safetensors").read_bytes()
    assert metrics.read_text().count("\n") == 3


def test_training_refuses_what_it_cannot_use(campus_walk, trained, tmp_path, capsys):
    with pytest.raises(SatsfmError, match="at least 2 sites"):
        train("retrieval", [campus_walk], tmp_path / "one", TINY)
    with pytest.raises(SatsfmError, match="holds a training run already"):
        train("retrieval", [campus_walk, campus_walk], trained, TINY)
    assert main(["train", "retrieval", "--sites", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r")]) == 2
    assert "site folder" in capsys.readouterr().err
    assert main(["train", "retrieval", "--sites", str(campus_walk), "--out", str(tmp_path / "r"),
                 "--preset", "huge"]) == 2  # fmt: skip
    assert "unknown training preset 'huge'" in capsys.readouterr().err


def test_the_learned_backend_gives_top_k_placements_flagged_retrieval_only(trained, campus_walk, tmp_path):
    conf = dataclasses.replace(CrossviewConfig(), backend="learned", top_k=3,
                               learned=LearnedConfig(weights=str(trained)))  # fmt: skip
    hyps = crossview_run(campus_walk, tmp_path / "out", conf)
    assert len(hyps.images) == 14
    for image in hyps.images.values():
        assert len(image.hypotheses) == 3 and image.status.startswith("retrieval only")
        assert 0.0 < image.confidence <= 1.0
        positions = [(h.east_m, h.north_m) for h in image.hypotheses]
        assert all(math.dist(a, b) >= 35.0 for k, a in enumerate(positions) for b in positions[k + 1 :])


def test_the_satellite_features_are_kept_beside_the_outputs_and_taken_up_again(trained, campus_walk, tmp_path):
    """The retriever's satellite features go to ``OUT/crossview/satellite/``; a run that finds them there reads
    them (the same hypotheses from them, others from altered ones), and other satellite pixels get their own."""
    import rasterio
    from safetensors.numpy import load_file, save_file

    conf = dataclasses.replace(CrossviewConfig(), backend="learned", top_k=3,
                               learned=LearnedConfig(weights=str(trained)))  # fmt: skip
    first = crossview_run(campus_walk, tmp_path / "first", conf)
    (kept,) = (tmp_path / "first" / "crossview" / "satellite").glob("retrieval-*.safetensors")
    again = tmp_path / "again" / "crossview" / "satellite"
    shutil.copytree(kept.parent, again)
    assert crossview_run(campus_walk, tmp_path / "again", conf).images == first.images
    altered = tmp_path / "altered" / "crossview" / "satellite"
    shutil.copytree(kept.parent, altered)
    save_file({"features": load_file(kept)["features"][..., ::-1].copy()}, altered / kept.name)
    moved = crossview_run(campus_walk, tmp_path / "altered", conf)
    assert any(moved.images[s].hypotheses[0] != first.images[s].hypotheses[0] for s in first.images)

    site = tmp_path / "site"
    shutil.copytree(campus_walk, site)
    (raster,) = (site / "maxar").glob("*.tif")
    with rasterio.open(raster, "r+") as ds:
        ds.write(ds.read() // 2)
    shutil.copytree(kept.parent, tmp_path / "darker" / "crossview" / "satellite")
    crossview_run(site, tmp_path / "darker", conf)
    assert len(list((tmp_path / "darker" / "crossview" / "satellite").glob("retrieval-*.safetensors"))) == 2


@pytest.fixture(scope="module")
def trained_fine(campus_walk, one_camera_walk, tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "fine"
    conf = dataclasses.replace(TINY, crop_jitter_m=4.0, model=dataclasses.replace(TINY.model, headings=16))
    train("fine", [campus_walk, one_camera_walk], out, conf)
    return out


def test_a_fine_run_records_its_refinement_and_its_refined_errors(trained_fine):
    record = json.loads((trained_fine / "config.json").read_text())
    assert record["model_name"] == "fine" and record["train"]["refine"]["iterations"] == 4
    with (trained_fine / "metrics.csv").open() as f:
        row = next(csv.DictReader(f))
    assert 0.0 <= float(row["val_median_m"]) < 100.0 and 0.0 <= float(row["val_median_deg"]) <= 180.0


def test_each_loader_refuses_the_other_model(trained, trained_fine):
    assert weights_of(trained_fine, "fine").refine.iterations == 4
    with pytest.raises(SatsfmError, match="holds a retrieval model, not a fine matcher"):
        weights_of(trained, "fine")
    with pytest.raises(SatsfmError, match="holds a fine model, not a retriever"):
        weights_of(trained_fine)


def test_the_learned_backend_refines_each_retrieved_placement_near_it(trained, trained_fine, campus_walk, tmp_path):
    """With a fine matcher, the hypotheses are the retrieved placements refined: each within the fine
    window (4 m) of one retrieved placement and 45 deg of its heading, ranked by their score."""
    learned = LearnedConfig(weights=str(trained))
    retrieved = crossview_run(campus_walk, tmp_path / "retrieved", dataclasses.replace(CrossviewConfig(),
                              backend="learned", top_k=3, learned=learned))  # fmt: skip
    conf = dataclasses.replace(CrossviewConfig(), backend="learned", top_k=3,
                               learned=dataclasses.replace(learned, fine_weights=str(trained_fine)))  # fmt: skip
    refined = crossview_run(campus_walk, tmp_path / "refined", conf)
    for stem, image in refined.images.items():
        assert len(image.hypotheses) == 3 and not image.status.startswith("retrieval only")
        scores = [h.score for h in image.hypotheses]
        assert scores == sorted(scores, reverse=True)
        for h in image.hypotheses:
            assert any(math.dist((h.east_m, h.north_m), (r.east_m, r.north_m)) <= 4.0 + 1e-6
                       and abs((h.heading_deg - r.heading_deg + 180.0) % 360.0 - 180.0) <= 45.0 + 1e-6
                       for r in retrieved.images[stem].hypotheses)  # fmt: skip


def test_the_ensemble_pools_both_backends_by_their_calibrated_probability(
    trained, trained_fine, campus_walk, one_camera_walk, walk_run, tmp_path, capsys
):
    """Calibrated on one site (its truth the labels), matched by itself and after its SfM, the ensemble on
    another ranks each image's hypotheses of both backends by the probability its backend's map of the
    image's condition gives its score (SfM's gravity for the images SfM registered); a calibration of
    other settings, or none, is refused in one line."""
    models = ["--weights", str(trained), "--fine-weights", str(trained_fine), "--top-k", "2"]
    cal = tmp_path / "cal"
    assert main(["calibrate", "--sites", str(one_camera_walk), "--out", str(cal), *models]) == 0
    calibration = read_calibration(cal)
    assert set(calibration.maps) == {OWN_GRAVITY, SFM_GRAVITY} and calibration.sites == (one_camera_walk.name,)
    assert 'backend = "ensemble"' in (cal / "config.toml").read_text().splitlines()
    for condition, maps in calibration.maps.items():
        assert set(maps) == {"classical", "learned"}
        for score_map in maps.values():
            assert list(score_map.probabilities) == sorted(score_map.probabilities)
            assert score_map.hypotheses >= (14 if condition == OWN_GRAVITY else 2)
    with (cal / "labels.csv").open() as f:
        labels = list(csv.DictReader(f))
    assert len(labels) == sum(m.hypotheses for maps in calibration.maps.values() for m in maps.values())
    for condition, maps in calibration.maps.items():  # each map's spread: its right hypotheses' error per axis
        for part, score_map in maps.items():
            right = [float(r["distance_m"]) for r in labels if (r["condition"], r["part"]) == (condition, part)
                     and float(r["distance_m"]) <= 5.0]  # fmt: skip
            spread_m = math.sqrt(sum(d * d for d in right) / len(right) / 2) if right else 0.0
            assert score_map.spread_m == pytest.approx(spread_m)
    assert {r["condition"] for r in labels} == {OWN_GRAVITY, SFM_GRAVITY}
    sfm, sfm_out = walk_run
    shutil.copytree(sfm_out / "sfm", tmp_path / "run" / "sfm")  # the crossview command takes its gravity
    run = ["crossview", str(campus_walk), "--out", str(tmp_path / "run"), "--backend", "ensemble"]
    assert main([*run, "--score-calibration", str(cal), *models]) == 0
    hyps = read_hypotheses(tmp_path / "run" / "crossview" / "hypotheses.json")
    # the images matched with SfM's gravity: those given a submodel's whose gravity the check kept
    kept = {r["submodel"] for r in json.loads((tmp_path / "run" / "crossview" / "gravity.json").read_text())
            ["submodels"] if r["kept"]}  # fmt: skip
    registered = {stem for stem, (sub, _, _) in gravity_by_submodel(sfm.submodels).items() if sub in kept}
    assert hyps.backend == "ensemble" and len(hyps.images) == 14 and 0 < len(registered & set(hyps.images)) < 14
    for stem, image in hyps.images.items():
        probabilities = [h.probability for h in image.hypotheses]
        assert probabilities == sorted(probabilities, reverse=True) and image.confidence == probabilities[0]
        assert len(image.hypotheses) <= 4 and {h.backend for h in image.hypotheses} == {"classical", "learned"}
        condition = SFM_GRAVITY if stem in registered else OWN_GRAVITY
        for h in image.hypotheses:
            assert h.probability == pytest.approx(calibration.probability(h.backend, h.score, condition))
            assert h.sigma_m == calibration.score_map(h.backend, condition).spread_m
    capsys.readouterr()
    assert main([*run, "--score-calibration", str(cal), *models[:-1], "3"]) == 2
    assert "fitted with other settings of the classical backend" in capsys.readouterr().err
    assert main([*run, *models]) == 2
    assert capsys.readouterr().err.strip().endswith("needs a score calibration of these models (--score-calibration "
                                                    "CAL, from satsfm calibrate)")  # fmt: skip
