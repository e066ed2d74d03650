"""An interrupted cross-view run resumes where it stopped and ends with the same files."""

import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from satsfm.cli import main


def _tagged_processes(tag: str) -> list[int]:
    """The processes whose environment holds ``tag`` (``NAME=value``)."""
    pids = []
    for environ in Path("/proc").glob("[0-9]*/environ"):
        try:
            if tag.encode() in environ.read_bytes().split(b"\0"):
                pids.append(int(environ.parent.name))
        except OSError:  # gone meanwhile, or not ours to read
            pass
    return pids


def test_a_killed_crossview_run_redoes_only_the_images_it_had_not_finished(campus_walk, walk_run, tmp_path, caplog):
    """``satsfm crossview`` on the campus walk (classical, its SfM's gravity), killed once about half of
    its 14 images are finished, then run again: it takes the finished ones from ``crossview/images/``
    (what they taught the ground map with them), redoes the rest, and writes the same hypotheses and
    submission, byte for byte, as a run never interrupted. The killed run's worker processes end with it."""
    _, walk_out = walk_run
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    for out in (whole, cut):
        shutil.copytree(walk_out / "sfm", out / "sfm")
    assert main(["crossview", str(campus_walk), "--out", str(whole)]) == 0
    n = len(list((campus_walk / "ground").iterdir()))

    command = [sys.executable, "-m", "satsfm", "crossview", str(campus_walk), "--out", str(cut)]
    tag = f"SATSFM_TEST_RUN={tmp_path}"  # in the environment of the run and of every process it starts
    env = dict(os.environ, SATSFM_TEST_RUN=str(tmp_path))
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    images = cut / "crossview" / "images"
    deadline = time.monotonic() + 600
    while len(list(images.glob("*.json"))) - 1 < n // 2:  # less settings.json
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.02)
    assert len(_tagged_processes(tag)) >= 3  # the run, its fork server and its workers
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 10
    while _tagged_processes(tag) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _tagged_processes(tag)
    finished = len(list(images.glob("*.json"))) - 1
    assert n // 2 <= finished < n and not (cut / "crossview" / "hypotheses.json").exists()

    with caplog.at_level(logging.INFO, logger="satsfm"):
        assert main(["crossview", str(campus_walk), "--out", str(cut)]) == 0
    assert f"resumed: {finished} of {n} images finished by an earlier run, {n - finished} redone" in caplog.text
    written = sorted(p.relative_to(whole) for p in (whole / "crossview").rglob("*") if p.is_file())
    assert written == sorted(p.relative_to(cut) for p in (cut / "crossview").rglob("*") if p.is_file())
    assert len(written) == n + 3  # hypotheses, config, gravity check and a prediction per image; the resume folder gone
    for path in written:
        assert (whole / path).read_bytes() == (cut / path).read_bytes(), path
