"""`satsfm run` keeps the pass whose alignment more cross-view evidence backs."""

import json

import satsfm.run as run_module
from satsfm.config import RunConfig
from satsfm.crossview.config import CrossviewConfig


def _tree(folder):
    """Every file under ``folder`` but the logs, by relative path, with its bytes."""
    return {str(f.relative_to(folder)): f.read_bytes() for f in sorted(folder.rglob("*"))
            if f.is_file() and "logs" not in f.parts}  # fmt: skip


def test_a_second_pass_less_backed_than_the_first_is_set_aside(campus_walk, tmp_path, monkeypatch):
    """The support is made to favour the first pass (the choice's inputs, not what is tested): ``OUT/``
    takes the first pass's SfM and cross-view results and aligns them as the first pass's own alignment
    did, the second pass's outputs move to ``OUT/second/``, and a rerun keeps the choice without redoing
    either pass."""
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
    run_module.run(campus_walk, out, conf)
    assert len(calls) == 2 and (out / "passes.json").stat().st_mtime_ns == before
    assert (out / "second" / "sfm").is_dir()
