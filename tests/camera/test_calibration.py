"""A user's calibration file: read and checked, used as given by SfM and the cross-view stage."""

import json
import shutil

import numpy as np
import pycolmap
import pytest

from satsfm import sfm
from satsfm.camera.calibration import read_calibration
from satsfm.camera.prior import read_image_cameras
from satsfm.cli import main
from satsfm.crossview.pipeline import image_queries
from satsfm.errors import SatsfmError
from satsfm.io.site import load_site
from satsfm.synthetic.generate import load_site_record
from tests.conftest import write_site

K = {"fx": 500.0, "fy": 501.0, "cx": 3.5, "cy": 2.5, "k1": -0.05, "columns": 8, "rows": 6}


def _write(tmp_path, data) -> str:
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(data))
    return str(path)


def test_per_image_and_per_device_entries_and_rescaling(tmp_path):
    site = load_site(write_site(tmp_path / "site", {"a": None, "b": None, "c": None}))
    big = {"fx": 1000.0, "cx": 7.5, "cy": 5.5, "columns": 16, "rows": 12}
    phone = {**K, "make": "Acme", "model": "A1"}
    data = {"cameras": {"phone": phone}, "images": {"a": "phone", "b": {"intrinsics": big}}}
    calib = read_calibration(_write(tmp_path, data), site.stems)
    assert calib.for_image("a", None).fx == 500.0 and calib.for_image("c", ("ACME", "a1")).fy == 501.0
    assert calib.for_image("c", ("Acme", "B2")) is None
    cameras, unreadable = read_image_cameras(site, _write(tmp_path, data))
    assert unreadable == [] and cameras["a.png"].calibrated and cameras["c.png"].source == "none"
    b = cameras["b.png"].intrinsics  # calibrated at 16 x 12, the image is 8 x 6
    assert (b.fx, b.cx, b.cy, b.width) == (500.0, 3.5, 2.5, 8)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"images": {"zz": K}}, "image 'zz' is not in the site"),
        ({"images": {"a": "nope"}}, "names camera 'nope'"),
        ({"images": {"a": {"fy": 3.0}}}, "intrinsics need fx and the principal point"),
        ({"images": {"a": {**K, "fx": "wide"}}}, "images.a.fx: expected a number"),
        ({"images": {"a": {**K, "fx": -2.0}}}, "focal lengths must be positive"),
        ({"cameras": [K]}, '"cameras" must be an object'),
        ({"lenses": {}}, 'expected "cameras" and/or "images", got lenses'),
    ],
)
def test_bad_calibration_files_give_one_line_errors(tmp_path, data, message):
    site = write_site(tmp_path / "site", {"a": None})
    with pytest.raises(SatsfmError, match=message):
        read_calibration(_write(tmp_path, data), load_site(site).stems)


def test_a_calibration_of_another_aspect_is_refused_and_the_cli_says_so_in_one_line(tmp_path, capsys):
    site = write_site(tmp_path / "site", {"a": None})
    path = _write(tmp_path, {"images": {"a": {**K, "columns": 8, "rows": 8}}})
    with pytest.raises(SatsfmError, match="calibrated for 8x8 px, the image is 8x6 px"):
        read_image_cameras(load_site(site), path)
    assert (
        main(["sfm", str(site), "--out", str(tmp_path / "out"), "--calibration", str(tmp_path / "missing.json")]) == 2
    )
    assert capsys.readouterr().err.strip().splitlines() == [
        f"satsfm: error: file not found: {tmp_path / 'missing.json'}"
    ]


def test_sfm_keeps_a_calibration_fixed_and_the_crossview_stage_uses_it(campus_walk, tmp_path):
    """The true intrinsics of one device, given as its make and model: SfM's camera for it is exactly
    that (OPENCV, never refined), the other devices are self-calibrated, and every query of that device
    carries the calibration."""
    record, _ = load_site_record(campus_walk)
    device = record["devices"][0]
    calibration = {"cameras": {"first": {k: device[k] for k in ("fx", "fy", "cx", "cy", "k1", "k2")} |
                                        {"columns": device["width"], "rows": device["height"],
                                         "make": device["make"], "model": device["model"]}}}  # fmt: skip
    site = tmp_path / "site"
    shutil.copytree(campus_walk / "ground", site / "ground")
    shutil.copytree(campus_walk / "maxar", site / "maxar")
    path = _write(tmp_path, calibration)
    result = sfm.run(site, tmp_path / "out", sfm.SfmConfig(num_neighbors=8), calibration=path)
    rec = pycolmap.Reconstruction(result.submodels[0].path)
    given = [c for c in rec.cameras.values() if c.model.name == "OPENCV"]
    expected = [device["fx"], device["fy"], device["cx"] + 0.5, device["cy"] + 0.5, device["k1"], device["k2"], 0, 0]
    assert len(given) == 1 and np.allclose(given[0].params, expected)
    assert all(c.model.name == "SIMPLE_RADIAL" for c in rec.cameras.values() if c.camera_id != given[0].camera_id)
    queries = image_queries(load_site(site), result.submodels, path)
    first = [q for q in queries if record["images"][q.stem]["device"] == 0]
    assert first and all(q.intrinsics_source == "calibration" and q.intrinsics.fx == device["fx"] for q in first)
    assert {q.intrinsics_source for q in queries if q not in first} <= {"sfm", "exif-35mm"}
