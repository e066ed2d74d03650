"""`satsfm align` end to end: real SfM on a synthetic walk, simulated cross-view hypotheses."""

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from satsfm import sfm
from satsfm.alignment.pipeline import run
from satsfm.alignment.refine import RefineConfig
from satsfm.alignment.split import AlignConfig
from satsfm.cli import main
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.hypotheses import read_hypotheses, write_hypotheses
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.crossview.simulated import SimulatedConfig
from satsfm.errors import SatsfmError
from satsfm.evaluation.cvgl import score_site
from satsfm.io.submission import SIMULATION_LABEL, read_predictions
from satsfm.settings import read_toml
from satsfm.sfm.submodel import read_submodels


def aligned_stems(poses) -> set[str]:
    return {s for s, p in poses.items() if p.status == "aligned"}


@pytest.fixture(scope="module")
def aligned_run(campus_walk, tmp_path_factory):
    out = tmp_path_factory.mktemp("align-run")
    sfm.run(campus_walk, out, sfm.SfmConfig(num_neighbors=8))
    settings = {"outlier_rate": 0.3, "sigma_m": 3.0, "sigma_deg": 5.0, "topk_recall": 0.5}
    crossview_run(campus_walk, out, CrossviewConfig(backend="simulated", seed=3, simulated=SimulatedConfig(**settings)))
    return out, run(out)


def test_every_image_is_geo_localized_and_beats_its_cross_view_estimate(campus_walk, aligned_run):
    out, poses = aligned_run
    site = campus_walk.name
    assert len(poses) == 14
    largest = json.loads((out / "sfm" / "summary.json").read_text())["submodels"][0]
    assert largest["num_images"] >= 10
    assert sum(p.status == "aligned" for p in poses.values()) >= largest["num_images"]
    # the rest: aligned too, or (a 3-image submodel cannot outvote 30% outliers) their cross-view top-1
    assert all(p.status == "aligned" or p.status.startswith("crossview-fallback") for p in poses.values())
    ours = score_site(campus_walk, out / "submission" / site)
    crossview = score_site(campus_walk, out / "crossview" / "submission" / site)
    baseline = score_site(campus_walk, out / "baseline" / "submission" / site)
    print(f"median / P90 error: ours {ours.median_error_m:.2f} / {ours.p90_error_m:.2f} m, cross-view top-1 "
          f"{crossview.median_error_m:.2f} / {crossview.p90_error_m:.2f} m, baseline {baseline.median_error_m:.2f} / "
          f"{baseline.p90_error_m:.2f} m; heading median ours {ours.median_heading_error_deg:.2f} deg")  # fmt: skip
    assert ours.n_scored == 14 and not ours.missing
    assert ours.median_error_m < 2.0 and ours.p90_error_m < crossview.p90_error_m
    assert ours.median_heading_error_deg < 5.0  # 8 inliers with 5 deg heading noise each: ~2 deg of yaw, plus pitch
    preds = read_predictions(out / "submission" / site)
    assert all(0.0 <= p.confidence <= 1.0 and p.pitch_deg is not None for p in preds.values())


def test_outputs_are_written(aligned_run):
    out, poses = aligned_run
    cameras = json.loads((out / "export" / "cameras.geojson").read_text())
    assert len(cameras["features"]) == 14
    assert sum(f["properties"]["status"] == "aligned" for f in cameras["features"]) >= 10
    summary = json.loads((out / "consensus" / "summary.json").read_text())
    assert summary["submodels"][0]["reliable"]
    alignment = json.loads((out / "aligned" / "alignment.json").read_text())
    assert alignment["parts"][0]["similarity"]["scale"] > 0
    refinement = alignment["refinement"]  # the prior bundle adjustment: off by default, its priors counted
    assert refinement == {"refined": False, "num_priors": refinement["num_priors"], "reason": "switched off"}
    assert 8 <= refinement["num_priors"] <= len(aligned_stems(poses))
    merged = pycolmap.Reconstruction(out / "aligned" / "model")
    aligned = aligned_stems(poses)
    assert {Path(merged.image(i).name).stem for i in merged.reg_image_ids()} == aligned
    assert merged.num_points3D() > 100 and merged.compute_mean_reprojection_error() < 1.0
    for i in merged.reg_image_ids():  # the merged cameras are where the submission says
        pose = poses[Path(merged.image(i).name).stem]
        assert np.allclose(merged.image(i).projection_center(), [pose.east_m, pose.north_m, pose.up_m], atol=1e-6)
    assert (out / "export" / "points.ply").stat().st_size > 1000


def test_a_prior_bundle_adjustment_that_flips_the_walk_is_undone(aligned_run, tmp_path):
    """The refinement switched on: the walk's cameras lie on an arc and their priors are 3 m off, so
    COLMAP's Sim3 to them flips the model over its length; that is undone, the submission as aligned."""
    out, poses = aligned_run
    shutil.copytree(out / "sfm", tmp_path / "sfm")
    shutil.copytree(out / "crossview", tmp_path / "crossview")
    refined_poses = run(tmp_path, AlignConfig(refine=RefineConfig(enabled=True)))
    refinement = json.loads((tmp_path / "aligned" / "alignment.json").read_text())["refinement"]
    print(f"\n{refinement}")
    assert not refinement["refined"] and refinement["turned_median_deg"] > 90.0
    assert refinement["reason"].startswith("undone: it turned the cameras by")
    for stem, pose in poses.items():
        assert np.allclose([pose.east_m, pose.north_m], [refined_poses[stem].east_m, refined_poses[stem].north_m])


def test_outliers_of_a_submodel_with_an_untrusted_up_are_not_carried(aligned_run, tmp_path):
    """Images no hypothesis supports stay with their submodel's alignment when its up is trusted, and get
    their cross-view fallback when it is not (a bent model: its levelled geometry is wrong)."""
    out, _ = aligned_run
    hyps = read_hypotheses(out / "crossview" / "hypotheses.json")
    moved = sorted(Path(n).stem for n in read_submodels(out)[0].names)[:4]
    images = dict(hyps.images)
    far_m = [(150.0, 150.0), (-150.0, 100.0), (80.0, -160.0), (-120.0, -140.0)]  # no two agree
    for stem, (east, north) in zip(moved, far_m, strict=True):
        far = tuple(replace(h, east_m=east + 7.0 * j, north_m=north) for j, h in enumerate(images[stem].hypotheses))
        images[stem] = replace(images[stem], hypotheses=far)
    statuses = {}
    for tilt_deg in (None, 20.0):
        run_dir = tmp_path / f"tilt-{tilt_deg}"
        shutil.copytree(out / "sfm", run_dir / "sfm")
        write_hypotheses(run_dir / "crossview" / "hypotheses.json", replace(hyps, images=images))
        if tilt_deg is not None:
            for path in (run_dir / "sfm").glob("*/submodel.json"):
                record = json.loads(path.read_text())
                for im in record["images"]:
                    im["tilt_deg"] = tilt_deg
                path.write_text(json.dumps(record))
        poses = run(run_dir)
        statuses[tilt_deg] = {stem: poses[stem].status for stem in moved}
    assert set(statuses[None].values()) == {"aligned-outlier"}
    assert set(statuses[20.0].values()) == {"crossview-fallback: outlier of a submodel whose up is not trusted"}


def test_missing_stages_give_one_line_errors(tmp_path, capsys):
    with pytest.raises(SatsfmError, match="no sfm results"):
        run(tmp_path)
    assert main(["align", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip().startswith("satsfm: error:")


def test_satsfm_run_chains_the_stages_and_scores(campus_walk, tmp_path, capsys):
    argv = ["run", str(campus_walk), "--out", str(tmp_path), "--backend", "simulated", "--sim-outlier-rate", "0.3"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "Table 2" in out and "+Fail.Det." in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    ev = json.loads((tmp_path / "eval" / "summaries.json").read_text())
    assert summary["eval"] == ev
    print(json.dumps(ev, indent=1))
    # a 24 m walk, a few inliers of 3 m noise: about 15% scale noise, so only loose bounds here (the metric
    # scale is tested on full loops in test_acceptance.py); with the outliers the simulation drew for these
    # stems (half of the 14) the model can be too weakly backed to trust, and then nothing moves
    medians = ev["median_error_m"]
    assert medians["robust"] <= medians["ours"]
    if ev["submodels"]["unreliable"] == 0:
        assert medians["faildet"] < 3.0 and medians["ours"] > medians["robust"] >= medians["faildet"]
        assert ev["median_heading_error_deg"]["ours"] > ev["median_heading_error_deg"]["faildet"]
        assert abs(ev["scale"]["aligned"] - 1.0) < 0.25
    # the walk's last views (grass and a far corner) register in no model
    assert ev["images"]["input"] == ev["images"]["submitted"] == 14 and ev["images"]["sfm_registered"] >= 10
    assert ev["simulation"] is True
    assert ev["submodels"]["sfm"] >= 1 and ev["submodels"]["after_split"] >= ev["submodels"]["sfm"]
    for name in ("per_image.csv", "tables.md", "cdf.png"):
        assert (tmp_path / "eval" / name).stat().st_size > 100
    config = read_toml(tmp_path / "config.toml")
    assert config["crossview"]["backend"] == "simulated" and config["sfm"]["num_neighbors"] == 40
    assert config["crossview"]["simulated"]["outlier_rate"] == 0.3
    assert len(list((tmp_path / "submission" / campus_walk.name).glob("*.json"))) == 14
    # the second SfM pass started from the first's matches, pruned by its top-1s (30% outliers: some overruled)
    assert set(summary["timings_s"]) == {"first_sfm_s", "first_crossview_s", "sfm_s", "crossview_s", "first_align_s",
                                         "align_s"}  # fmt: skip
    passes = json.loads((tmp_path / "passes.json").read_text())
    second_pass = tmp_path / "second" if passes["kept"] == "first" else tmp_path
    first, second = (json.loads((d / "sfm" / "summary.json").read_text()) for d in (tmp_path / "first", second_pass))
    assert first["counts"]["verified_pairs"] == second["counts"]["verified_pairs"]
    assert second["counts"]["overruled_priors"] >= 1
    # the pass kept is the better backed: its support, the confidences of the views aligned where one of their
    # hypotheses agrees, is what the submission holds
    predictions = [json.loads(f.read_text()) for f in (tmp_path / "submission" / campus_walk.name).glob("*.json")]
    backed = sum(p["confidence"] for p in predictions if p["status"] == "aligned" + SIMULATION_LABEL)
    assert passes["support"][passes["kept"]] == pytest.approx(backed) == max(passes["support"].values())
    if ev["submodels"]["unreliable"] == 0:
        assert backed > 0


def test_satsfm_run_single_pass_maps_once(campus_walk, tmp_path):
    argv = ["run", str(campus_walk), "--out", str(tmp_path), "--backend", "simulated", "--single-pass"]
    assert main(argv) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary["timings_s"]) == {"sfm_s", "crossview_s", "align_s"} and not (tmp_path / "first").exists()
    assert read_toml(tmp_path / "config.toml")["resolve_doppelgangers"] is False
    assert summary["eval"]["images"]["submitted"] == 14


def test_a_simulated_run_says_so_everywhere(campus_walk, aligned_run, capsys):
    """Every prediction of a run on the simulated backend carries the label, alignment.json says so, and
    scoring it warns."""
    out, _ = aligned_run
    for folder in ("submission", "crossview/submission", "baseline/submission"):
        predictions = read_predictions(out / folder / campus_walk.name)
        assert len(predictions) == 14 and all(p.status.endswith(SIMULATION_LABEL) for p in predictions.values())
    assert json.loads((out / "aligned" / "alignment.json").read_text())["simulation"] is True
    assert main(["score", str(campus_walk), str(out / "submission")]) == 0
    assert "come from a SIMULATION" in capsys.readouterr().err


def test_without_the_report_extra_the_report_keeps_its_map_and_says_what_it_left_out(
    campus_walk, aligned_run, monkeypatch, caplog
):
    """matplotlib (``satsfm[report]``) missing: the figures are left out, said once, the map stays."""
    import sys

    from satsfm.evaluation import figures
    from satsfm.evaluation.report import write_report

    out, _ = aligned_run
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib raises ImportError
    figures.pyplot.cache_clear()
    try:
        page = write_report(out, campus_walk).read_text()
    finally:
        figures.pyplot.cache_clear()
    assert 'id="report-data"' in page and 'alt="consensus per submodel"' not in page
    assert "Figures left out" in page and "install 'satsfm[report]'" in caplog.text


def test_the_report_lists_every_part_with_its_reason_and_every_image_with_its_status(campus_walk, aligned_run):
    """The report's tables: one row per part of ``alignment.json`` with its reason, one per image with its
    full status and confidence as the alignment gave them and how the cross-view stage matched it."""
    import html
    import re

    from satsfm.evaluation.report import write_report

    out, poses = aligned_run
    page = write_report(out, campus_walk).read_text()
    parts = json.loads((out / "aligned" / "alignment.json").read_text())["parts"]

    def rows(table_id):
        table = re.search(rf'<table id="{table_id}">(.*?)</table>', page, re.S).group(1)
        body = re.findall(r"<tr>(.*?)</tr>", table)[1:]  # the first is the header
        return [[html.unescape(c) for c in re.findall(r"<td>(.*?)</td>", row)] for row in body]

    assert [(r[1], r[3]) for r in rows("parts")] == [(p["part"], p["reason"]) for p in parts]
    images = rows("images")
    assert sorted(r[0] for r in images) == sorted(poses) and len(images) == 14
    matched = json.loads((out / "crossview" / "hypotheses.json").read_text())["images"]
    for stem, status, confidence, *_, how in images:
        assert status == poses[stem].status
        assert float(confidence) == pytest.approx(poses[stem].confidence, abs=0.005)
        assert how == matched[stem]["status"]
