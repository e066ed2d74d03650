"""`satsfm demo` at a reduced size: synthesize, run every stage with the classical backend, report."""

import json
import re
import shutil

import pytest

from satsfm.cli import main


def test_demo_writes_a_self_contained_report(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--images", "10", "--half-extent", "60"]) == 0
    out = capsys.readouterr().out
    assert "Table 2" in out and f"report: {tmp_path / 'run' / 'report.html'}" in out
    page = (tmp_path / "run" / "report.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and 'id="report-data"' in page
    markup = re.sub(r"<script.*?</script>", "", page, flags=re.S)  # Leaflet's code holds a link it never shows
    assert not re.search(r'(src|href)="(http|//)', markup)  # nothing to fetch: the page stands alone
    assert "Table 3" in page and "config.toml" in page and "Consensus per submodel" in page
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["eval"]["images"]["submitted"] == 10  # every image, localized or flagged
    assert set(summary["timings_s"]) == {"first_sfm_s", "first_crossview_s", "sfm_s", "crossview_s", "first_align_s",
                                         "align_s", "heights_s"}  # fmt: skip
    passes = json.loads((tmp_path / "run" / "passes.json").read_text())
    assert passes["kept"] in ("first", "second") and passes["heights"]["images"] >= 0
    assert (tmp_path / "run" / "second").exists() == (passes["kept"] == "first")
    # a second demo reuses the site and every finished stage, and the choice of pass
    assert main(["demo", "--out", str(tmp_path), "--images", "10", "--half-extent", "60"]) == 0
    assert json.loads((tmp_path / "run" / "passes.json").read_text()) == passes
    _explore_in_headless_chromium(tmp_path / "run" / "report.html", n_images=10)


def _explore_in_headless_chromium(page_path, n_images):
    """The report in headless Chromium (Debian's package, driven by Playwright; .ci/run installs it where
    it can): no console error, no network request, one marker per image, and a click on a marker shows
    that camera's panel with its thumbnail and hypotheses."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no chromium on this machine: the render check needs it")
    from playwright.sync_api import sync_playwright

    errors, requests = [], []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=["--no-sandbox", "--disable-gpu"])
        page = browser.new_page(viewport={"width": 1280, "height": 1000})
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("request", lambda r: requests.append(r.url) if not r.url.startswith(("data:", "file:")) else None)
        page.goto(page_path.resolve().as_uri())
        markers = page.locator("path.camera[data-stem]")
        stems = markers.evaluate_all("els => els.map(e => e.getAttribute('data-stem'))")
        assert len(stems) == n_images == len(set(stems))
        markers.nth(3).click(force=True)
        panel = page.locator("#panel")
        assert panel.get_attribute("data-stem") == stems[3]
        assert panel.locator("img.thumb").count() == 1 and panel.locator("tr").count() >= 2
        assert stems[3] in panel.locator("h3.stem").inner_text()
        browser.close()
    assert errors == [] and requests == []


@pytest.mark.slow
def test_the_default_demo_runs_end_to_end_and_the_consensus_sharpens_what_it_places(tmp_path, capsys):
    """The README's demo as shipped (campus, 40 images on half the loop, the default three devices, the
    classical backend, seed 0). Measured at 2de6588: the matcher's top-1 within 5 m for 60% of the views
    (median 1.56 m); the consensus places the views it aligns within a metre (+Robust 0.73 m, +Fail.Det.
    0.76 m / 0.76 deg on 30 views, scale 1.019), and 80% of all within 5 m (the cameras' measured heights,
    40 of them, were dropped: less backed); but the walk's first eight views, which face the look-alike
    building close by, are matched on its twin, and the second pass cuts them off into a model of their own
    that aligns there: P90 174 m (the top-1 baseline's 175 m). Not a figure to quote
    (seed 0 is a tuning seed): the held-out suite's are."""
    assert main(["demo", "--out", str(tmp_path)]) == 0
    ev = json.loads((tmp_path / "run" / "summary.json").read_text())["eval"]
    median, heading = ev["median_error_m"], ev["median_heading_error_deg"]
    print(f"median ours {median['ours']:.2f} / robust {median['robust']:.2f} / faildet {median['faildet']:.2f} m "
          f"({ev['images']['faildet']} images), heading faildet {heading['faildet']:.2f} deg, "
          f"scale {ev['scale']['aligned']:.4f}, P90 {ev['p90_error_m']:.2f} m "
          f"(baseline {ev['baseline']['p90_error_m']:.2f} m), within 5 m {ev['fraction_within_5m']:.2f} "
          f"(top-1 {ev['fraction_within_5m_ours']:.2f})")  # fmt: skip
    assert median["faildet"] <= 1.0 and heading["faildet"] <= 1.0
    assert median["robust"] <= 0.8 * median["ours"]  # the consensus sharpens the right top-1s
    assert abs(ev["scale"]["aligned"] - 1.0) <= 0.03
    assert ev["fraction_within_5m"] >= ev["fraction_within_5m_ours"] + 0.1  # and places more than it gets
    assert ev["images"]["submitted"] == 40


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
