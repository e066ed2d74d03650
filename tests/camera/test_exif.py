"""Focal lengths from EXIF as Pillow reads it, and what is passed over."""

import numpy as np
import pytest
from PIL import Image

from satsfm.camera.exif import (
    TAG_EXIF_IFD,
    TAG_FOCAL_35MM,
    TAG_FOCAL_LENGTH,
    TAG_FOCAL_PLANE_UNIT,
    TAG_FOCAL_PLANE_X_RES,
    TAG_MAKE,
    TAG_MODEL,
    TAG_ORIENTATION,
    TAG_PIXEL_X_DIMENSION,
    exif_camera,
    focal_px_from_exif,
    hfov_deg,
)
from satsfm.camera.prior import image_camera


def _jpeg(tmp_path, tags: dict, sub_tags: dict, size=(640, 480)):
    exif = Image.Exif()
    for k, v in tags.items():
        exif[k] = v
    sub = exif.get_ifd(TAG_EXIF_IFD)
    for k, v in sub_tags.items():
        sub[k] = v
    path = tmp_path / "a.jpg"
    Image.fromarray(np.zeros((size[1], size[0], 3), np.uint8)).save(path, exif=exif)
    with Image.open(path) as im:
        return exif_camera(im)


def test_the_35mm_equivalent_gives_the_focal_by_the_diagonal(tmp_path):
    exif = _jpeg(
        tmp_path, {TAG_MAKE: "Acme", TAG_MODEL: "A1", TAG_ORIENTATION: 1}, {TAG_FOCAL_35MM: 26, TAG_FOCAL_LENGTH: 4.25}
    )
    assert (exif.make, exif.model, exif.orientation, exif.focal_length_mm) == ("Acme", "A1", 1, 4.25)
    focal, source, notes = focal_px_from_exif(exif, 640, 480)
    assert source == "exif-35mm" and focal == pytest.approx(26 * 800 / np.hypot(36, 24)) and notes == []
    assert hfov_deg(focal, 640) == pytest.approx(67.3, abs=0.1)  # a 26 mm phone lens on a 4:3 image


def test_focal_plane_resolution_and_the_sensor_table(tmp_path):
    # 4.3 mm on a 4.54 mm sensor 3264 px across, the image downsized to 1024 px
    plane = {TAG_FOCAL_LENGTH: 4.3, TAG_FOCAL_PLANE_X_RES: 3264 / 0.454, TAG_FOCAL_PLANE_UNIT: 3,
             TAG_PIXEL_X_DIMENSION: 3264}  # fmt: skip
    focal, source, _ = focal_px_from_exif(_jpeg(tmp_path, {}, plane), 1024, 768)
    assert source == "exif-focal-plane" and focal == pytest.approx(4.3 / 4.54 * 1024)
    table = _jpeg(tmp_path, {TAG_MAKE: "Canon", TAG_MODEL: "Canon EOS 80D"}, {TAG_FOCAL_LENGTH: 18.0})
    focal, source, _ = focal_px_from_exif(table, 6000, 4000)
    assert source == "exif-sensor-table" and focal == pytest.approx(18.0 / 22.3 * 6000)


@pytest.mark.parametrize(
    ("sub_tags", "note"),
    [
        ({TAG_FOCAL_35MM: 0}, "FocalLengthIn35mmFilm 0 mm ignored (not positive)"),
        ({TAG_FOCAL_35MM: 3000}, "FocalLengthIn35mmFilm 3000 mm ignored (a 0.7 deg field of view)"),
        ({TAG_FOCAL_35MM: 1}, "ignored (a 173.4 deg field of view)"),
        ({TAG_FOCAL_LENGTH: 4.25}, "FocalLength 4.25 mm without a sensor width"),
        ({}, None),
    ],
)
def test_absurd_or_unscalable_focal_lengths_give_no_prior_and_say_why(tmp_path, sub_tags, note):
    exif = _jpeg(tmp_path, {}, sub_tags)
    focal, source, notes = focal_px_from_exif(exif, 640, 480)
    assert (focal, source) == (None, "none")
    assert notes == [] if note is None else len(notes) == 1 and note in notes[0]
    camera = image_camera("a.jpg", (640, 480), exif, None)
    assert camera.intrinsics is None and camera.source == "none" and camera.notes == tuple(notes)


def test_an_image_without_exif_has_no_prior_and_a_rotated_one_says_so(tmp_path):
    path = tmp_path / "plain.png"
    Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(path)
    with Image.open(path) as im:
        exif = exif_camera(im)
    assert exif.device is None and focal_px_from_exif(exif, 64, 48)[:2] == (None, "none")
    rotated = _jpeg(tmp_path, {TAG_ORIENTATION: 6}, {TAG_FOCAL_35MM: 28})
    camera = image_camera("a.jpg", (640, 480), rotated, None)
    assert camera.source == "exif-35mm" and "Orientation 6" in camera.notes[0]
