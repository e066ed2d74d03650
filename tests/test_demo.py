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
