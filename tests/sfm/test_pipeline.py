"""The SfM stage end to end on small synthetic sites, with real pycolmap."""

import json
import logging
import os
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from satsfm import sfm
from satsfm.cli import main
from satsfm.errors import SatsfmError
from satsfm.io.jsonfile import write_json
from satsfm.sfm import colmap
from satsfm.sfm.colmap import VerifiedPair
from satsfm.sfm.pairs import PosePrior
from satsfm.sfm.pipeline import _keep_unpruned_if_they_register_more, _registered_names, submodel_links
from satsfm.sfm.submodel import gravity_pitch_roll_deg, read_submodel, write_submodel
from satsfm.synthetic.generate import load_site_record

from .conftest import centre_errors


def test_a_walk_becomes_metric_submodels(campus_walk, walk_run):
    """The walk of three devices registers but for its last views (grass, a road and a corner far off: 3 of
    14 register nowhere), with each device's camera self-calibrated from its EXIF prior."""
    result, out = walk_run
    record, _ = load_site_record(campus_walk)
    assert len(result.unregistered) <= 3 and 1 <= len(result.submodels) <= 2
    assert len({n for s in result.submodels for n in s.names}) == 14 - len(result.unregistered)
    assert len(result.submodels[0].images) >= 10
    for sub in result.submodels:
        errors, up_error_deg, _ = centre_errors(sub, record)
        print(f"submodel {sub.id}: {len(sub.images)} images, centre error median {np.median(errors):.3f} m, "
              f"max {errors.max():.3f} m, up {up_error_deg:.2f} deg")  # fmt: skip
        assert np.median(errors) <= 0.10
        if len(sub.images) >= 5:
            assert up_error_deg <= 2.0  # a straight walk, its devices held 0.5 m apart in height: about 1 deg
        # levelled yaws turn like the true headings (up to one unknown rotation)
        truth = np.array([record["images"][im.name[:-4]]["heading_grid_deg"] for im in sub.images])
        offset = (np.array([im.yaw_deg for im in sub.images]) - truth + 180.0) % 360.0 - 180.0
        spread = np.abs((offset - np.median(offset) + 180.0) % 360.0 - 180.0)
        assert spread.max() < 2.0
        assert all(im.tilt_deg < 15.0 for im in sub.images)
        # pitch and roll about the levelled up: the gravity the cross-view matcher takes
        if len(sub.images) >= 5:
            pitch_error = [im.pitch_deg - record["images"][im.name[:-4]]["pitch_deg"] for im in sub.images]
            roll_error = [im.roll_deg - record["images"][im.name[:-4]]["roll_deg"] for im in sub.images]
            print(f"  pitch error median {np.median(np.abs(pitch_error)):.2f} deg, "
                  f"roll {np.median(np.abs(roll_error)):.2f} deg")  # fmt: skip
            assert np.median(np.abs(pitch_error)) <= 1.5 and np.median(np.abs(roll_error)) <= 1.5
    # a split walk's pieces are linked by an image both hold or verified pairs across; one piece has no link
    links = result.summary["submodel_links"]
    if len(result.submodels) == 1:
        assert links == []
    else:
        assert [link["submodels"] for link in links] == [[0, 1]]
        assert links[0]["verified_pairs"] + links[0]["shared_images"] >= 1
    gravity = gravity_pitch_roll_deg(result.submodels)
    assert set(gravity) == {im.name[:-4] for sub in result.submodels for im in sub.images}
    for name in ("cameras.bin", "images.bin", "points3D.bin", "submodel.json"):
        assert (out / "sfm" / "0" / name).exists()
    assert read_submodel(out / "sfm" / "0").names == result.submodels[0].names


def test_submodel_links_count_shared_images_and_pairs_across_but_not_cut_ones():
    def pair(a, b, n):
        return VerifiedPair((a, b), np.zeros((n, 2), int), "CALIBRATED", 0.0)

    models = [{"a", "b", "c"}, {"c", "d"}, {"e"}]
    verified = [pair("a", "b", 90), pair("b", "d", 40), pair("a", "d", 60), pair("c", "d", 99), pair("a", "e", 35),
                pair("d", "e", 50), pair("b", "x", 70)]  # fmt: skip
    links = submodel_links(verified, models, cut={("d", "e")})
    assert links == [
        {"submodels": [0, 1], "shared_images": 1, "verified_pairs": 2, "max_inliers": 60},  # c-d lies inside model 1
        {"submodels": [0, 2], "shared_images": 0, "verified_pairs": 1, "max_inliers": 35},
    ]
    assert submodel_links(verified, models, cut=set())[-1] == {"submodels": [1, 2], "shared_images": 0,
                                                                "verified_pairs": 1, "max_inliers": 50}  # fmt: skip


def test_pairs_come_from_retrieval_and_logs_go_to_a_file(walk_run):
    result, out = walk_run
    pairs = (out / "sfm" / "pairs.txt").read_text().splitlines()
    assert 14 * 8 / 2 <= len(pairs) < 14 * 13 / 2  # top-8 each, symmetrised, not exhaustive
    assert result.summary["counts"]["pairs"] == len(pairs)
    assert list((out / "sfm" / "logs").glob("colmap.log.*"))


def test_colmap_writes_to_its_log_while_satsfm_log_lines_reach_the_terminal(tmp_path, capfd, monkeypatch):
    """Within ``colmap_log_to`` what writes to the process's stderr (COLMAP, through glog) lands in the log
    folder, and satsfm's own log lines (a handler on the root logger writing to ``sys.stderr``, as the CLI
    sets one up) still reach the terminal."""
    with open(2, "w", closefd=False) as terminal:  # file descriptor 2 itself, as the interpreter's stderr
        monkeypatch.setattr(sys, "stderr", terminal)
        handler = logging.StreamHandler(sys.stderr)
        logging.getLogger().addHandler(handler)
        try:
            with colmap.colmap_log_to(tmp_path / "logs"):
                os.write(2, b"a line from COLMAP\n")
                logging.getLogger("satsfm.sfm.pipeline").warning("a line from satsfm")
        finally:
            logging.getLogger().removeHandler(handler)
    err = capfd.readouterr().err
    assert "a line from satsfm" in err and "a line from COLMAP" not in err
    assert (tmp_path / "logs" / "colmap-stderr.log").read_text() == "a line from COLMAP\n"


def test_rerun_resumes_without_redoing_steps(campus_walk, walk_run):
    result, out = walk_run
    db_mtime = (out / "sfm" / "database.db").stat().st_mtime_ns
    model_mtime = (out / "sfm" / "0" / "images.bin").stat().st_mtime_ns
    again = sfm.run(campus_walk, out, sfm.SfmConfig(num_neighbors=8))
    assert (out / "sfm" / "database.db").stat().st_mtime_ns == db_mtime
    assert (out / "sfm" / "0" / "images.bin").stat().st_mtime_ns == model_mtime
    assert [s.names for s in again.submodels] == [s.names for s in result.submodels]
    steps = json.loads((out / "sfm" / "steps.json").read_text())
    assert set(steps) == {"features", "pairs", "matches", "prune", "mapping"}


def test_a_fresh_run_gives_the_same_models(campus_walk, walk_run, tmp_path):
    """Image ids follow the names (not the extractor threads' finishing order), verification is seeded
    and mapping runs on one thread: the pairs and the models' images are the same. The poses were the
    same to the bit here (8 of 8 runs, in one process and beside busy loops) but not in two CI runs (an
    entry of a camera's pose 7e-4 and 1.3e-2 off; in the second its centre 0.4e-2 model units, about
    0.8 cm, and its rotation 0.11 deg), so they are compared in metres (the scale of the fit to the
    truth), at half the accuracy the walk test asks (0.10 m), and to 0.25 deg."""
    result, out = walk_run
    record, _ = load_site_record(campus_walk)
    again = sfm.run(campus_walk, tmp_path, sfm.SfmConfig(num_neighbors=8))
    with pycolmap.Database.open(tmp_path / "sfm" / "database.db") as db:
        ids = {im.name: im.image_id for im in db.read_all_images()}
    assert [ids[n] for n in sorted(ids)] == list(range(1, len(ids) + 1))
    assert (tmp_path / "sfm" / "pairs.txt").read_text() == (out / "sfm" / "pairs.txt").read_text()
    assert [s.names for s in again.submodels] == [s.names for s in result.submodels]
    for sub in result.submodels:
        metres_per_unit = centre_errors(sub, record)[2]
        first = pycolmap.Reconstruction(out / "sfm" / str(sub.id))
        second = pycolmap.Reconstruction(tmp_path / "sfm" / str(sub.id))
        for image_id, image in first.images.items():
            other = second.images[image_id]
            shift_m = metres_per_unit * np.linalg.norm(image.projection_center() - other.projection_center())
            turn = image.cam_from_world().rotation.matrix() @ other.cam_from_world().rotation.matrix().T
            turn_deg = np.degrees(np.arccos(np.clip((np.trace(turn) - 1.0) / 2.0, -1.0, 1.0)))
            assert shift_m <= 0.05 and turn_deg <= 0.25


def test_a_second_pass_prunes_by_priors_from_the_first_passes_matches(campus_walk, walk_run, tmp_path):
    """``matches_from`` copies the first pass's features, pairs and matches. With priors as the truth
    says the walk keeps its models: at most one pair is cut, and the priors the neighbours overrule (their
    relative yaws, from the pairs as the uncalibrated EXIF cameras verified them, disagree by 12-24 deg on
    four views) stay within a few metres of the truth. A view that the priors put 60 m off is voted back."""
    result, out = walk_run
    record, _ = load_site_record(campus_walk)
    priors = {stem: PosePrior(*im["center_grid_m"][:2], im["heading_grid_deg"])
              for stem, im in record["images"].items()}  # fmt: skip
    conf = sfm.SfmConfig(num_neighbors=8)
    again = sfm.run(campus_walk, tmp_path / "true", conf, priors, pairs_from_priors=False, matches_from=out)
    steps = json.loads((tmp_path / "true" / "sfm" / "steps.json").read_text())
    assert steps == json.loads((out / "sfm" / "steps.json").read_text()) | {"prune": steps["prune"]}
    assert (tmp_path / "true" / "sfm" / "pairs.txt").read_text() == (out / "sfm" / "pairs.txt").read_text()
    assert again.summary["counts"]["pruned_pairs"] <= 1
    voted = json.loads((tmp_path / "true" / "sfm" / "pruned_pairs.json").read_text())["overruled_priors"]
    for stem, p in voted.items():
        assert np.hypot(p["east_m"] - priors[stem].east_m, p["north_m"] - priors[stem].north_m) < 5.0
    assert [s.names for s in again.submodels] == [s.names for s in result.submodels]

    far = sorted(priors)[7]
    moved = dict(priors) | {far: PosePrior(priors[far].east_m + 60.0, priors[far].north_m, priors[far].heading_deg)}
    pruned = sfm.run(campus_walk, tmp_path / "moved", conf, moved, pairs_from_priors=False, matches_from=out)
    record = json.loads((tmp_path / "moved" / "sfm" / "pruned_pairs.json").read_text())
    back = record["overruled_priors"][far]  # its neighbours outvote it
    assert np.hypot(back["east_m"] - priors[far].east_m, back["north_m"] - priors[far].north_m) < 10.0
    assert not [p for p in record["pruned"] if far in (Path(n).stem for n in p["names"])]
    assert [s.names for s in pruned.submodels] == [s.names for s in result.submodels]


def test_a_second_pass_that_cuts_the_first_passes_pairs_keeps_its_models(campus_walk, walk_run, tmp_path, caplog):
    """A second pass from the first's matches whose priors cut what the first pass cut (nothing: one
    image's prior alone judges no pair) maps nothing: its models and their links are the first pass's,
    file for file, and ``pruned_pairs.json`` says where they came from."""
    result, out = walk_run
    record, _ = load_site_record(campus_walk)
    stem, image = sorted(record["images"].items())[0]
    priors = {stem: PosePrior(*image["center_grid_m"][:2], image["heading_grid_deg"])}
    with caplog.at_level(logging.INFO, logger="satsfm.sfm.pipeline"):
        again = sfm.run(campus_walk, tmp_path, sfm.SfmConfig(num_neighbors=8), priors, pairs_from_priors=False,
                        matches_from=out)  # fmt: skip
    assert again.summary["counts"]["pruned_pairs"] == 0 == result.summary["counts"]["pruned_pairs"]
    assert "its models kept, not mapped again" in caplog.text
    mapper_logged = ["incremental_pipeline" in "".join(p.read_text() for p in (d / "sfm" / "logs").glob("colmap.log.*"))
                     for d in (out, tmp_path)]  # fmt: skip
    assert mapper_logged == [True, False]  # COLMAP's mapper, which logged the first pass's mapping, never ran
    assert [s.names for s in again.submodels] == [s.names for s in result.submodels]
    for sub in result.submodels:
        for name in ("cameras.bin", "images.bin", "points3D.bin", "submodel.json"):
            assert (tmp_path / "sfm" / sub.path.name / name).read_bytes() == (sub.path / name).read_bytes()
    links = (tmp_path / "sfm" / "submodel_links.json").read_text()
    assert links == (out / "sfm" / "submodel_links.json").read_text()
    assert json.loads((tmp_path / "sfm" / "pruned_pairs.json").read_text())["models_from"] == str(out / "sfm")


def test_a_second_pass_that_cuts_other_pairs_maps_once_with_the_first_passes_cameras(campus_walk, walk_run,
                                                                                      tmp_path, caplog):  # fmt: skip
    """A second pass whose priors cut pairs the first pass kept (the walk's last four views put 200 m east)
    maps once, COLMAP's mapper loading the database once against the first pass's twice (a mapping, then
    one with the self-calibrated cameras), and its models hold the cameras as the first pass calibrated
    them, to the last bit."""
    result, out = walk_run
    record, _ = load_site_record(campus_walk)
    shift_from = len(record["images"]) - 4
    priors = {stem: PosePrior(im["center_grid_m"][0] + (200.0 if k >= shift_from else 0.0), im["center_grid_m"][1],
                              im["heading_grid_deg"])
              for k, (stem, im) in enumerate(sorted(record["images"].items(), key=lambda kv: kv[0][-4:]))}  # fmt: skip
    with caplog.at_level(logging.INFO, logger="satsfm.sfm.pipeline"):
        again = sfm.run(campus_walk, tmp_path, sfm.SfmConfig(num_neighbors=8), priors, pairs_from_priors=False,
                        matches_from=out)  # fmt: skip
    pruned = json.loads((tmp_path / "sfm" / "pruned_pairs.json").read_text())
    assert pruned["pruned"] and "kept_unpruned_models" not in pruned and "models_from" not in pruned
    assert "self-calibrated on" not in caplog.text
    mappings = ["".join(p.read_text() for p in (d / "sfm" / "logs").glob("colmap.log.*")).count("] Loading database")
                for d in (out, tmp_path)]  # fmt: skip
    assert mappings == [2, 1]
    assert again.summary["num_registered"] == result.summary["num_registered"]

    def cameras(submodels):
        return {im.name: im.camera for s in submodels for im in s.images}

    first, second = cameras(result.submodels), cameras(again.submodels)
    assert second and all(second[name] == first.get(name) for name in second)


def test_pruned_models_that_register_fewer_images_give_way_to_the_unpruned(walk_run, tmp_path):
    result, out = walk_run
    sfm_dir = tmp_path / "sfm"
    rec = pycolmap.Reconstruction(out / "sfm" / "0")
    rec.deregister_frame(rec.image(sorted(rec.reg_image_ids())[0]).frame_id)  # as if a cut had stranded it
    write_submodel(rec, 0, sfm_dir / "0")
    write_json(sfm_dir / "pruned_pairs.json", {"verified": 30, "pruned": []})
    _keep_unpruned_if_they_register_more(out / "sfm", sfm_dir)
    kept = sorted(d for d in sfm_dir.iterdir() if d.is_dir())
    assert [read_submodel(d).names for d in kept] == [s.names for s in result.submodels]
    record = json.loads((sfm_dir / "pruned_pairs.json").read_text())["kept_unpruned_models"]
    registered = result.summary["num_registered"]
    assert (record["registered_unpruned"], record["registered_pruned"]) == (
        registered,
        len(result.submodels[0].images) - 1,
    )


def test_an_image_two_models_hold_counts_once_as_registered(walk_run):
    """What decides whether self-calibration's second mapping is kept: the images registered, each once
    (two overlapping models of 53 and 8 views over 60 images register 60, not 61)."""
    result, _ = walk_run
    rec = pycolmap.Reconstruction(result.submodels[0].path)
    assert len(_registered_names({1: rec, 2: rec})) == rec.num_reg_images() == len(result.submodels[0].images)


def test_unreadable_images_are_listed_and_the_rest_reconstructed(campus_walk, walk_run, tmp_path):
    site = tmp_path / "site"
    shutil.copytree(campus_walk, site)
    (site / "ground" / "broken.jpg").write_bytes(b"not a jpeg")
    result = sfm.run(site, tmp_path / "out", sfm.SfmConfig(num_neighbors=8))
    assert result.unreadable == ("broken.jpg",)
    assert result.summary["unreadable"] == ["broken.jpg"]
    assert len({n for s in result.submodels for n in s.names}) == walk_run[0].summary["num_registered"]


def test_identical_images_give_a_flagged_empty_result(campus_walk, tmp_path):
    site = tmp_path / "same"
    (site / "ground").mkdir(parents=True)
    image = next((campus_walk / "ground").iterdir())
    for k in range(5):
        shutil.copy(image, site / "ground" / f"copy{k}.jpg")
    result = sfm.run(site, tmp_path / "out")
    assert result.submodels == ()
    assert len(result.unregistered) == 5
    assert json.loads((tmp_path / "out" / "sfm" / "summary.json").read_text())["num_registered"] == 0


def test_bad_input_gives_one_line_errors(tmp_path, capsys):
    with pytest.raises(SatsfmError, match="site folder not found"):
        sfm.run(tmp_path / "missing", tmp_path / "out")
    (tmp_path / "empty" / "ground").mkdir(parents=True)
    with pytest.raises(SatsfmError, match="has no images"):
        sfm.run(tmp_path / "empty", tmp_path / "out")
    (tmp_path / "junk" / "ground").mkdir(parents=True)
    (tmp_path / "junk" / "ground" / "a.jpg").write_bytes(b"junk")
    assert main(["sfm", str(tmp_path / "junk"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"satsfm: error: site {tmp_path / 'junk'}: none of its 1 images can be read"]
    with pytest.raises(SatsfmError, match=r"abs_pose_min_inlier_ratio must be in \[0, 1\], got 1.5"):
        sfm.run(tmp_path / "junk", tmp_path / "out", sfm.SfmConfig(abs_pose_min_inlier_ratio=1.5))


def test_images_without_exif_get_self_calibrated_cameras(campus_walk, walk_run, tmp_path):
    """With no EXIF at all (and one image at another size), every image size is one camera that starts
    from a guess (1.2 x the longest side, COLMAP told it is one) and is calibrated on the model."""
    from PIL import Image

    record, _ = load_site_record(campus_walk)
    site = tmp_path / "no-exif"
    (site / "ground").mkdir(parents=True)
    for path in sorted((campus_walk / "ground").iterdir()):
        with Image.open(path) as im:
            im.save(site / "ground" / path.name, quality=95)  # pixels only
    big = cv2.imread(str(next((site / "ground").iterdir())))
    cv2.imwrite(str(site / "ground" / "other-size.jpg"), cv2.resize(big, (320, 240)))
    result = sfm.run(site, tmp_path / "out", sfm.SfmConfig(num_neighbors=8))
    with pycolmap.Database.open(tmp_path / "out" / "sfm" / "database.db") as db:
        cameras = db.read_all_cameras()
    assert len(cameras) == len({(d["width"], d["height"]) for d in record["devices"]}) + 1
    assert not any(c.has_prior_focal_length for c in cameras)
    registered = sum(len(s.images) for s in result.submodels)
    truth = {(d["width"], d["height"]): d["fx"] for d in record["devices"]}
    rec = pycolmap.Reconstruction(result.submodels[0].path)
    focal_errors = {(c.width, c.height): c.params[0] / truth[c.width, c.height] - 1 for c in rec.cameras.values()
                    if (c.width, c.height) in truth}  # fmt: skip
    print(f"{registered} of 15 registered without EXIF; focal errors {focal_errors}")
    assert all(c.model.name == "SIMPLE_RADIAL" for c in rec.cameras.values())
    assert registered >= walk_run[0].summary["num_registered"] - 2


def test_cameras_without_exif_are_calibrated_from_two_starts_and_the_better_mapping_kept(campus_walk, tmp_path,
                                                                                        caplog):  # fmt: skip
    """With EXIF stripped from a third of the walk, each image size without EXIF is one guessed camera; SfM
    maps from COLMAP's guess and from the EXIF cameras' median 35 mm-equivalent focal length, keeps the
    mapping that registers more images at a lower reprojection error, and its guessed cameras end within
    8% of their devices' focal lengths."""
    import logging
    import re

    from PIL import Image

    record, _ = load_site_record(campus_walk)
    site = tmp_path / "some-exif"
    shutil.copytree(campus_walk / "ground", site / "ground")
    for path in sorted((site / "ground").iterdir())[1::3]:
        with Image.open(path) as im:
            im.load()
        im.save(path, quality=95)  # pixels only
    with caplog.at_level(logging.INFO, logger="satsfm.sfm.pipeline"):
        result = sfm.run(site, tmp_path / "out", sfm.SfmConfig(num_neighbors=8))
    (line,) = [r.getMessage() for r in caplog.records if "without a focal length prior" in r.getMessage()]
    found = re.search(r"map (\d+) images at ([\d.]+) px, at [\d.]+ mm .* (\d+) at ([\d.]+) px: (.*) kept", line)
    assert found is not None, line
    guess, start = (int(found[1]), -float(found[2])), (int(found[3]), -float(found[4]))
    assert found[5] == ("the latter" if start > guess else "COLMAP's guess")
    assert sum(len(s.images) for s in result.submodels) >= max(guess[0], start[0]) - 1  # an image two models hold
    truth = {(d["width"], d["height"]): d["fx"] for d in record["devices"]}
    with pycolmap.Database.open(tmp_path / "out" / "sfm" / "database.db") as db:
        guessed = {c.camera_id for c in db.read_all_cameras() if not c.has_prior_focal_length}
    rec = pycolmap.Reconstruction(result.submodels[0].path)
    errors = [c.params[0] / truth[c.width, c.height] - 1 for c in rec.cameras.values() if c.camera_id in guessed]
    print(f"{line}; refined focal errors of the cameras without EXIF: {np.round(errors, 3)}")
    assert errors and max(abs(e) for e in errors) <= 0.08
