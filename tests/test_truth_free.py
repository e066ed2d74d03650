"""Inference never reads the truth: a site run with and without its ``reference/`` and ``site.json`` gives
the same bytes (classical backend, both passes of ``satsfm run``; SfM on one thread, whose verification
then repeats exactly: ``SfmConfig.num_threads``)."""

import shutil

from satsfm.cli import main


def _outputs(run_dir):
    """Every inference output of a run folder, by path relative to it."""
    files = [run_dir / "crossview" / "hypotheses.json", *sorted((run_dir / "aligned" / "model").iterdir())]
    for folder in ("crossview/submission", "submission", "baseline/submission"):
        files += sorted((run_dir / folder).rglob("*.json"))
    return {str(f.relative_to(run_dir)): f.read_bytes() for f in files}


def test_inference_outputs_are_the_same_without_the_truth(campus_walk, tmp_path):
    with_truth = tmp_path / "with" / campus_walk.name
    without = tmp_path / "without" / campus_walk.name
    shutil.copytree(campus_walk, with_truth)
    shutil.copytree(campus_walk, without)
    shutil.rmtree(without / "reference")
    (without / "site.json").unlink()
    for site in (with_truth, without):
        assert main(["run", str(site), "--out", str(site.parent / "run"), "--top-k", "2", "--threads", "1"]) == 0
    a, b = _outputs(with_truth.parent / "run"), _outputs(without.parent / "run")
    assert sorted(a) == sorted(b) and len(a) > 3 * 14
    assert [name for name in a if a[name] != b[name]] == []
    assert (with_truth.parent / "run" / "eval" / "summaries.json").exists()  # scored where the truth is
    assert not (without.parent / "run" / "eval").exists()


def test_a_classical_setting_given_in_a_config_file_reaches_the_run_and_its_result(campus_walk, tmp_path):
    """The ground map switched off in a TOML file: the run writes it in its config.toml, the cross-view
    stage records it, and no view waits for a ground map."""
    from satsfm.crossview.hypotheses import read_hypotheses
    from satsfm.settings import read_toml

    config = tmp_path / "settings.toml"
    config.write_text("[crossview.classical]\nground_map = false\n")
    out = tmp_path / "run"
    assert main(["run", str(campus_walk), "--out", str(out), "--config", str(config), "--single-pass"]) == 0
    written = read_toml(out / "config.toml")
    assert written["crossview"]["classical"]["ground_map"] is False and written["resolve_doppelgangers"] is False
    hyps = read_hypotheses(out / "crossview" / "hypotheses.json")
    assert hyps.meta["ground_map"] is False
    assert not [im.status for im in hyps.images.values() if "ground map" in im.status]
