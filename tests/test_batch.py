"""``satsfm batch``: sites through ``satsfm run`` locally and on a local 2-CPU Ray cluster, the leaderboard."""

import json
import os
import shutil
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from satsfm.batch import batch
from satsfm.cli import main
from satsfm.config import BatchConfig, RunConfig
from satsfm.crossview.config import CrossviewConfig
from satsfm.evaluation.cvgl import score_site

SIMULATED = RunConfig(crossview=CrossviewConfig(backend="simulated"))


@pytest.fixture(scope="module")
def sites(campus_walk, one_camera_walk, tmp_path_factory):
    """Two sites and one that fails: its images without a satellite raster."""
    bad = tmp_path_factory.mktemp("batch") / "no-raster"
    shutil.copytree(campus_walk / "ground", bad / "ground")
    return [campus_walk, one_camera_walk, bad]


@pytest.fixture(scope="module")
def local_batch(sites, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch-local")
    return batch(sites, out, BatchConfig(run=SIMULATED)), out


def _submissions(out, names):
    return {p.relative_to(out): p.read_bytes() for name in names for p in (out / name / "submission").rglob("*.json")}


def test_the_leaderboard_scores_each_site_as_satsfm_score_and_reports_the_one_that_failed(sites, local_batch):
    board, out = local_batch
    names = [s.name for s in sites]
    assert list(board["sites"]) == names and json.loads((out / "leaderboard.json").read_text()) == board
    for site in sites[:2]:
        entry, score = board["sites"][site.name], score_site(site, out / site.name / "submission")
        assert entry["error"] is None and entry["images"] == 14 and entry["time_s"] > 0
        assert (entry["p90_error_m"], entry["median_error_m"], entry["fraction_within_5m"]) == (
            score.p90_error_m, score.median_error_m, score.fraction_within_5m)  # fmt: skip
    failed = board["sites"]["no-raster"]
    assert failed["error"].startswith(f"site {sites[2]} has no satellite raster") and "\n" not in failed["error"]
    assert failed["p90_error_m"] is None and board["sites_scored"] == 2
    assert board["mean_p90_error_m"] == np.mean([board["sites"][s.name]["p90_error_m"] for s in sites[:2]])
    page = (out / "index.html").read_text()
    assert all(f'href="{s.name}/report.html"' in page for s in sites[:2]) and "no-raster/report.html" not in page
    table = (out / "leaderboard.md").read_text()
    assert sum(line.startswith(f"| {sites[0].name} |") for line in table.splitlines()) == 2  # scores, Table 3


def test_a_ray_batch_with_a_worker_killed_gives_the_same_submissions(sites, local_batch, tmp_path):
    """On a local 2-CPU Ray cluster, each site a task (its images tasks of their own): the worker running
    the first site is killed mid-run, Ray runs the task again (resuming the site's folder), and every
    submission is byte-identical to the local batch's."""
    _, local_out = local_batch
    out = tmp_path / "ray"
    killed: list[int] = []

    def kill_one_site_worker():
        deadline = time.monotonic() + 300
        while not killed and time.monotonic() < deadline:
            ps = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
            pids = [int(line.split()[0]) for line in ps.splitlines() if "ray::_run_site_on_ray" in line]
            if pids and (out / sites[0].name / "first" / "sfm").exists():
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
            time.sleep(0.2)

    killer = threading.Thread(target=kill_one_site_worker)
    killer.start()
    board = batch(sites, out, BatchConfig(executor="ray", workers=2, run=SIMULATED))
    killer.join()
    assert killed, "no site task was seen running"
    names = [s.name for s in sites[:2]]
    assert _submissions(out, names) == _submissions(local_out, names)
    assert [board["sites"][n]["p90_error_m"] for n in names] == [
        local_batch[0]["sites"][n]["p90_error_m"] for n in names
    ]
    assert board["sites"]["no-raster"]["error"] == local_batch[0]["sites"]["no-raster"]["error"]


def test_the_classical_images_on_ray_and_in_two_processes_give_the_local_hypotheses(campus_walk, walk_run, tmp_path):
    """The classical matcher's images as Ray tasks and in two worker processes of this machine (both
    rounds: the views that teach the ground map, then those that waited for it, the satellite spectra and
    the map sent once): the same hypotheses."""
    from satsfm.crossview.pipeline import run as crossview_run
    from satsfm.executor import PoolExecutor
    from satsfm.scaleout import RayExecutor
    from satsfm.sfm.submodel import read_submodels

    _, walk_out = walk_run
    submodels = read_submodels(walk_out)
    crossview_run(campus_walk, tmp_path / "local", submodels=submodels)
    with RayExecutor(workers=2) as executor:
        hyps = crossview_run(campus_walk, tmp_path / "ray", submodels=submodels, executor=executor)
    assert any("ground map of" in h.status for h in hyps.images.values())  # the second round ran
    crossview_run(campus_walk, tmp_path / "pool", submodels=submodels, executor=PoolExecutor(2))
    for where in ("ray", "pool"):
        for name in ("hypotheses.json", "config.json"):
            assert (tmp_path / where / "crossview" / name).read_bytes() == (
                tmp_path / "local" / "crossview" / name
            ).read_bytes()


def test_batch_bad_input_gives_one_line_errors(tmp_path, capsys):
    assert main(["batch", "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.strip() == "satsfm: error: satsfm batch needs one or more SITE folders"
    assert main(["batch", str(tmp_path / "nowhere"), "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.strip() == f"satsfm: error: site folder not found: {tmp_path / 'nowhere'}"
    (tmp_path / "a" / "x").mkdir(parents=True)
    (tmp_path / "b" / "x").mkdir(parents=True)
    assert main(["batch", str(tmp_path / "a" / "x"), str(tmp_path / "b" / "x"), "--out", str(tmp_path / "o")]) == 2
    assert "two sites share the name 'x'" in capsys.readouterr().err
    assert main(["batch", str(tmp_path / "a" / "x"), "--out", str(tmp_path / "o"), "--executor", "spark"]) == 2
    assert capsys.readouterr().err.strip() == "satsfm: error: unknown executor 'spark' (known: local, ray)"


@pytest.mark.slow
def test_four_sites_on_ray_and_locally_give_byte_identical_submissions(tmp_path):
    """Four small generated sites (campus, two-zones, degraded, sparse; 12 views each, tuning seeds), the
    classical backend: ``--executor ray --workers 2`` and ``--executor local`` write the same submissions,
    and each site's leaderboard P90 is ``satsfm score``'s."""
    from satsfm.synthetic.config import SynthConfig
    from satsfm.synthetic.generate import synthesize_site

    sites = [synthesize_site(SynthConfig(scenario=scenario, n_images=12, seed=seed, **knobs), tmp_path / "sites" / name)
             for name, scenario, seed, knobs in (("campus", "campus", 3, {"loop_fraction": 0.2, "half_extent_m": 60.0}),
                                                 ("two-zones", "two-zones", 4, {}),
                                                 ("degraded", "degraded", 5, {"degraded_step": 2}),
                                                 ("sparse", "sparse", 6, {}))]  # fmt: skip
    boards = {}
    for executor in ("local", "ray"):
        assert main(["batch", *map(str, sites), "--out", str(tmp_path / executor), "--executor", executor]) == 0
        boards[executor] = json.loads((tmp_path / executor / "leaderboard.json").read_text())
    names = [s.name for s in sites]
    assert _submissions(tmp_path / "ray", names) == _submissions(tmp_path / "local", names)
    for site in sites:
        score = score_site(site, tmp_path / "ray" / site.name / "submission")
        assert boards["ray"]["sites"][site.name]["p90_error_m"] == score.p90_error_m
        assert boards["local"]["sites"][site.name]["p90_error_m"] == score.p90_error_m
