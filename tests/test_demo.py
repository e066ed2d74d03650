"""`satsfm demo` at a reduced size: synthesize, run every stage with the classical backend, report."""

import json
import re

from satsfm.cli import main


def test_demo_writes_a_self_contained_report(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--images", "10", "--half-extent", "60"]) == 0
    out = capsys.readouterr().out
    assert "Table 2" in out and f"report: {tmp_path / 'run' / 'report.html'}" in out
    page = (tmp_path / "run" / "report.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and page.count('src="data:image/png;base64,') == 2
    assert not re.search(r'(src|href)="(http|//)', page)  # nothing to fetch: the page stands alone
    assert "Table 3" in page and "config.json" in page
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["eval"]["images"]["submitted"] == 10  # every image, localized or flagged
    assert set(summary["timings_s"]) == {"crossview_s", "sfm_s", "align_s"}
    # a second demo reuses the site and every finished stage
    assert main(["demo", "--out", str(tmp_path), "--images", "10", "--half-extent", "60"]) == 0


def test_run_bad_input_gives_one_line_errors(tmp_path, capsys):
    import cv2
    import numpy as np

    missing = main(["run", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")])
    (tmp_path / "bare" / "ground").mkdir(parents=True)
    no_images = main(["run", str(tmp_path / "bare"), "--out", str(tmp_path / "o")])
    cv2.imwrite(str(tmp_path / "bare" / "ground" / "a.png"), np.zeros((8, 8, 3), np.uint8))
    no_raster = main(["run", str(tmp_path / "bare"), "--out", str(tmp_path / "o")])
    lines = capsys.readouterr().err.strip().splitlines()
    assert (missing, no_images, no_raster) == (2, 2, 2)
    assert [line.split(":")[1].strip() for line in lines] == ["error"] * 3
    assert "site folder not found" in lines[0] and "has no images" in lines[1]
    assert "has no satellite raster" in lines[2]
