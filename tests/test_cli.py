"""The command line, run as a user runs it: in a subprocess, checking exit codes and output."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from satsfm.io.submission import Prediction, write_prediction
from tests.conftest import write_geotiff, write_site

REF = {"extrinsics": {"lat": 39.1623696, "lon": -76.8923970, "alt": 10.0, "omega": 90.0, "phi": -35.0, "kappa": 0.0}}


def satsfm(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "satsfm", *map(str, args)], capture_output=True, text=True, timeout=120
    )


def test_import_is_light():
    heavy = ("torch", "pycolmap", "rasterio", "cv2")
    code = f"import sys, satsfm; print([m for m in {heavy!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_score_prints_and_writes_json(tmp_path):
    site = write_site(tmp_path / "WRIVA-CVGL-DEV-002", {"a": REF, "b": REF})
    write_prediction(tmp_path / "pred", Prediction("a", 39.1623696, -76.8923970, 35.0, 0.0))
    result = satsfm("score", site, tmp_path / "pred", "--json", tmp_path / "score.json")
    assert result.returncode == 0, result.stderr
    assert "1/2 images scored, 1 missing" in result.stdout
    assert "P90 0.00 m" in result.stdout and "heading error:    P90 0.00 deg" in result.stdout
    data = json.loads((tmp_path / "score.json").read_text())
    assert data["missing"] == ["b"] and data["scorer_key"] == "dev-002-geo-rmse-se90"


def test_info_describes_rasters(tmp_path):
    site = write_site(tmp_path / "s", {"a": REF})
    write_geotiff(site / "maxar" / "sat.tif", np.zeros((3, 20, 20), np.uint8), crs="EPSG:32618",
                  origin_xy=(336000.0, 4336000.0), pixel_size=0.5)  # fmt: skip
    result = satsfm("info", site)
    assert result.returncode == 0, result.stderr
    assert "1 images, 1 with reference metadata" in result.stdout
    assert "EPSG:32618" in result.stdout and "GSD 0.500 x 0.500 m" in result.stdout


@pytest.mark.parametrize("case", ["raster_without_crs", "no_images", "malformed_json", "missing_site"])
def test_bad_input_gives_one_line_error(tmp_path, case):
    site = write_site(tmp_path / "s", {"a": REF})
    (tmp_path / "pred").mkdir()
    if case == "raster_without_crs":
        write_geotiff(
            site / "maxar" / "sat.tif", np.zeros((1, 8, 8), np.uint8), crs=None, origin_xy=(0, 0), pixel_size=1
        )
        result, expected = satsfm("info", site), "has no CRS"
    elif case == "no_images":
        (site / "ground" / "a.png").unlink()
        result, expected = satsfm("score", site, tmp_path / "pred"), "has no images"
    elif case == "malformed_json":
        (site / "reference" / "a.json").write_text('{"extrinsics": ')
        result, expected = satsfm("score", site, tmp_path / "pred"), "malformed JSON"
    else:
        result, expected = satsfm("score", tmp_path / "nowhere", tmp_path / "pred"), "site folder not found"
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("satsfm: error:") and expected in lines[0], result.stderr


def test_score_on_the_example_site():
    root = Path(__file__).resolve().parents[1] / "examples"
    result = satsfm("score", root / "example-site", root / "example-predictions")
    assert result.returncode == 0, result.stderr
    assert "8/9 images scored, 1 missing" in result.stdout
    assert "P90 11.15 m, median 3.80 m, within 5 m 55.6% of 9" in result.stdout


def test_every_setting_is_a_flag_and_print_config_round_trips(tmp_path):
    """``--print-config`` prints every setting of ``satsfm run`` as TOML; each appears in ``--help``; the
    file read back with ``--config`` and a flag on top resolves to the same settings but that one."""
    from satsfm.settings import read_toml

    printed = satsfm("run", "--print-config")
    assert printed.returncode == 0, printed.stderr
    path = tmp_path / "run.toml"
    path.write_text(printed.stdout)
    data = read_toml(path)

    def keys(table, prefix=""):
        for key, value in table.items():
            yield from keys(value, f"{prefix}{key}.") if isinstance(value, dict) else [prefix + key]

    flags = [f"--{k.replace('_', '-')}" for k in keys(data)]
    help_text = satsfm("run", "--help").stdout
    assert len(flags) > 75 and [f for f in flags if f not in help_text] == []
    again = satsfm("run", "--config", path, "--crossview.classical.feature", "gray", "--print-config")
    assert again.returncode == 0, again.stderr
    changed = again.stdout.replace('feature = "gray"', 'feature = "exg"')
    assert changed == printed.stdout and 'feature = "gray"' in again.stdout


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ("[crossview]\ntop_k = 'five'\n", "crossview.top_k: expected an integer, got 'five'"),
        ("[crossview.classical]\nfov = 3\n", "crossview.classical: unknown setting 'fov'"),
        ("[sfm\n", "malformed TOML"),
    ],
)
def test_bad_config_files_give_one_line_errors(tmp_path, toml, message):
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    result = satsfm("run", "--config", path, "--print-config")
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and message in lines[0], result.stderr


def test_synth_seeds_writes_a_collection_one_site_per_seed(tmp_path):
    result = satsfm("synth", "sparse", "--seeds", "100-101", "--images", "2", "--half-extent", "40",
                    "--out", tmp_path / "sites")  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in (tmp_path / "sites").iterdir()) == ["sparse-100", "sparse-101"]
    assert len(list((tmp_path / "sites" / "sparse-101" / "ground").iterdir())) == 2
    bad = satsfm("synth", "--seeds", "9-x", "--out", tmp_path / "bad")
    assert bad.returncode == 2 and bad.stderr.strip() == "satsfm: error: --seeds takes A-B or A, got '9-x'"
    heldout = satsfm("synth", "--seeds", "9000-9001", "--images", "2", "--out", tmp_path / "held")
    assert heldout.returncode == 2 and "held-out seed" in heldout.stderr and not (tmp_path / "held").exists()


def test_train_says_what_it_needs(tmp_path):
    no_sites = satsfm("train", "retrieval", "--out", tmp_path / "run")
    assert no_sites.returncode == 2 and "needs --sites" in no_sites.stderr
