"""`satsfm run` keeps the pass whose alignment more cross-view evidence backs."""

import json
from dataclasses import replace

import satsfm.run as run_module
from satsfm.alignment.split import AlignConfig
from satsfm.config import RunConfig
from satsfm.crossview.config import CrossviewConfig


def _tree(folder):
    """Every file under ``folder`` but the logs, by relative path, with its bytes."""
    return {str(f.relative_to(folder)): f.read_bytes() for f in sorted(folder.rglob("*"))
            if f.is_file() and "logs" not in f.parts}  # fmt: skip


def test_a_second_pass_less_backed_than_the_first_is_set_aside(campus_walk, tmp_path, monkeypatch):
    """The support is made to favour the first pass (the choice's inputs, not what is tested): ``OUT/``
    takes the first pass's SfM and cross-view results and aligns them as the first pass's own alignment
    did, the second pass's outputs move to ``OUT/second/``, and a rerun (in this process alone this time)
    keeps the choice without redoing either pass."""
    calls = []
    monkeypatch.setattr(run_module, "alignment_support", lambda poses: calls.append(poses) or 2.0 - len(calls))
    out = tmp_path / "run"
    conf = RunConfig(crossview=CrossviewConfig(top_k=2))
    run_module.run(campus_walk, out, conf)
    assert len(calls) == 2
    passes = json.loads((out / "passes.json").read_text())
    assert passes["kept"] == "first" and passes["support"] == {"first": 1.0, "second": 0.0}
    for name in ("sfm", "crossview"):
        assert _tree(out / name) == _tree(out / "first" / name)
    assert _tree(out / "submission") == _tree(out / "first" / "submission")
    for name in ("sfm", "crossview", "aligned", "submission"):
        assert (out / "second" / name).is_dir()
    assert json.loads((out / "second" / "sfm" / "steps.json").read_text())["prune"] != json.loads(
        (out / "sfm" / "steps.json").read_text())["prune"]  # fmt: skip
    before = (out / "passes.json").stat().st_mtime_ns
    run_module.run(campus_walk, out, replace(conf, workers=1))
    assert len(calls) == 2 and (out / "passes.json").stat().st_mtime_ns == before
    assert (out / "second" / "sfm").is_dir()

    # other alignment settings: both passes aligned and chosen between again, neither's SfM nor cross-view
    # stage redone (the second pass's outputs back in OUT/ to resume, then set aside again); SfM's
    # summary.json holds the run's timings
    def stages():
        return {k: v for name in ("sfm", "crossview") for k, v in _tree(out / "second" / name).items()
                if not k.endswith("summary.json")}  # fmt: skip

    def stamps():
        results = [*(out / "second" / "sfm").rglob("*.bin"), out / "second" / "crossview" / "hypotheses.json"]
        return {f: f.stat().st_mtime_ns for f in results}

    before_stages, before_stamps = stages(), stamps()
    run_module.run(campus_walk, out, RunConfig(crossview=conf.crossview, align=AlignConfig(min_outliers_to_split=4)))
    assert len(calls) == 4 and json.loads((out / "passes.json").read_text())["kept"] == "first"
    assert stages() == before_stages and stamps() == before_stamps and len(before_stamps) >= 4


def test_the_cameras_measured_heights_are_matched_again_and_the_better_backed_kept(one_camera_walk, tmp_path):
    """The one-camera walk (held at 1.6 m): its reliable part's cameras measure 1.6 m within 0.1 m; the
    kept pass's cross-view stage runs again at those heights (its statuses say so), and of it and the stage
    before, the one whose placements are backed more is in ``OUT/`` (ties: the measured), the other in
    ``OUT/unmeasured/`` or ``OUT/measured/``; a rerun redoes neither."""
    out = tmp_path / "run"
    run_module.run(one_camera_walk, out, RunConfig())
    passes = json.loads((out / "passes.json").read_text())
    heights = passes["heights"]
    before = passes["support"][passes["kept"]]
    print(f"support {before:.2f} without the heights, {heights['support']:.2f} with; kept: {heights['kept']}")
    measured, unmeasured = (out, out / "unmeasured") if heights["kept"] else (out / "measured", out)
    alignment = json.loads((unmeasured / "aligned" / "alignment.json").read_text())
    assert heights["images"] == len(alignment["camera_heights_m"]) >= 10
    assert all(abs(h - 1.6) < 0.1 for h in alignment["camera_heights_m"].values())
    assert heights["kept"] == (heights["support"] >= before)
    statuses = {stem: image["status"] for stem, image in
                json.loads((measured / "crossview" / "hypotheses.json").read_text())["images"].items()}  # fmt: skip
    for stem, height_m in alignment["camera_heights_m"].items():
        assert f"{height_m:.2f} m above the ground, as its aligned SfM model measured it" in statuses[stem]
    assert "as its aligned SfM model measured it" not in json.dumps(
        json.loads((unmeasured / "crossview" / "hypotheses.json").read_text()))  # fmt: skip
    stamp = (out / "crossview" / "hypotheses.json").stat().st_mtime_ns
    run_module.run(one_camera_walk, out, RunConfig())
    assert json.loads((out / "passes.json").read_text()) == passes
    assert (out / "crossview" / "hypotheses.json").stat().st_mtime_ns == stamp
