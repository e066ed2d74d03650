"""An interrupted cross-view run resumes where it stopped and ends with the same files."""

import logging
import shutil
import subprocess
import sys
import time

from satsfm.cli import main


def test_a_killed_crossview_run_redoes_only_the_images_it_had_not_finished(campus_walk, walk_run, tmp_path, caplog):
    """``satsfm crossview`` on the campus walk (classical, its SfM's gravity), killed once about half of
    its 14 images are finished, then run again: it takes the finished ones from ``crossview/images/``
    (what they taught the ground map with them), redoes the rest, and writes the same hypotheses and
    submission, byte for byte, as a run never interrupted."""
    _, walk_out = walk_run
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    for out in (whole, cut):
        shutil.copytree(walk_out / "sfm", out / "sfm")
    assert main(["crossview", str(campus_walk), "--out", str(whole)]) == 0
    n = len(list((campus_walk / "ground").iterdir()))

    command = [sys.executable, "-m", "satsfm", "crossview", str(campus_walk), "--out", str(cut)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    images = cut / "crossview" / "images"
    deadline = time.monotonic() + 600
    while len(list(images.glob("*.json"))) - 1 < n // 2:  # less settings.json
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.02)
    proc.kill()
    proc.wait()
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
