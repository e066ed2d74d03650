"""EXIF GPS fixes read back from JPEGs written by Pillow, in the forms real cameras write them."""

import io

import numpy as np
import pytest
from PIL import Image
from PIL.TiffImagePlugin import IFDRational

from satsfm.gps.exif import (
    ALT,
    ALT_REF,
    DIRECTION,
    DIRECTION_REF,
    LAT,
    LAT_REF,
    LON,
    LON_REF,
    TAG_GPS_IFD,
    GpsFix,
    gps_ifd,
    read_gps,
    replace_exif,
)


def _jpeg(gps: dict) -> Image.Image:
    exif = Image.Exif()
    exif.get_ifd(TAG_GPS_IFD).update(gps)
    buffer = io.BytesIO()
    Image.fromarray(np.full((8, 8, 3), 100, np.uint8)).save(buffer, "JPEG", exif=exif)
    return Image.open(io.BytesIO(buffer.getvalue()))


@pytest.mark.parametrize("lat, lon", [(55.698303, 13.195097), (-33.856784, 151.215297), (40.689247, -74.044502),
                                      (-22.951916, -43.210487)])  # fmt: skip
def test_a_fix_round_trips_through_degrees_minutes_seconds_and_its_refs(lat, lon):
    fix = GpsFix(lat, lon, alt_m=-3.5, h_error_m=4.2, dop=6.0, heading_deg=-88.5)
    back, note = read_gps(_jpeg(gps_ifd(fix)))
    assert note == "EXIF GPS"
    east_m = (back.lon_deg - lon) * 111320 * np.cos(np.radians(lat))
    assert abs(back.lat_deg - lat) * 111320 < 0.01 and abs(east_m) < 0.01
    assert back.alt_m == pytest.approx(-3.5) and back.h_error_m == pytest.approx(4.2)
    assert back.dop == pytest.approx(6.0) and back.heading_deg == pytest.approx(-88.5)


def test_degrees_as_one_rational_or_decimal_minutes_read_the_same():
    one = read_gps(_jpeg({LAT_REF: "S", LAT: (IFDRational(3385678, 100000),), LON_REF: "E",
                          LON: (IFDRational(15121530, 100000),)}))[0]  # fmt: skip
    minutes = {LAT_REF: "S", LAT: (IFDRational(33), IFDRational(514068, 10000)), LON_REF: "E",
               LON: (IFDRational(151), IFDRational(129180, 10000))}  # fmt: skip
    decimal_minutes = read_gps(_jpeg(minutes))[0]
    for fix in (one, decimal_minutes):
        assert fix.lat_deg == pytest.approx(-33.85678, abs=1e-6) and fix.lon_deg == pytest.approx(151.2153, abs=1e-6)
        assert fix.alt_m is None and fix.heading_deg is None and fix.dop is None


def test_a_magnetic_direction_and_a_below_sea_level_ref_are_read_as_stated():
    fix = read_gps(_jpeg({**gps_ifd(GpsFix(10.0, 20.0)), ALT_REF: b"\x01", ALT: IFDRational(12),
                          DIRECTION_REF: "M", DIRECTION: IFDRational(90)}))  # fmt: skip
    assert fix[0].alt_m == -12.0 and fix[0].heading_deg is None and "magnetic" in fix[1]


@pytest.mark.parametrize("gps, why", [
    ({}, "no GPS position"),
    (gps_ifd(GpsFix(0.0, 0.0)), "exactly 0, 0"),
    ({LAT_REF: "N", LAT: (IFDRational(95), IFDRational(0), IFDRational(0)), LON_REF: "E", LON: (IFDRational(1),)},
     "not on the globe"),
    ({LAT_REF: "N", LAT: (IFDRational(1, 0),), LON_REF: "E", LON: (IFDRational(1),)}, "unreadable"),
])  # fmt: skip
def test_an_image_without_a_usable_fix_has_none_never_a_zero_position(gps, why):
    fix, note = read_gps(_jpeg(gps))
    assert fix is None and why in note


def test_replacing_the_exif_keeps_the_pixels_and_the_other_tags():
    buffer = io.BytesIO()
    rgb = np.random.default_rng(0).integers(0, 255, (32, 48, 3), dtype=np.uint8)
    exif = Image.Exif()
    exif[271] = "Make"
    Image.fromarray(rgb).save(buffer, "JPEG", exif=exif)
    original = buffer.getvalue()
    exif.get_ifd(TAG_GPS_IFD).update(gps_ifd(GpsFix(1.5, 2.5)))
    changed = replace_exif(original, exif.tobytes())
    with Image.open(io.BytesIO(original)) as a, Image.open(io.BytesIO(changed)) as b:
        assert np.array_equal(np.asarray(a), np.asarray(b))
        assert b.getexif()[271] == "Make" and read_gps(b)[0].lat_deg == pytest.approx(1.5)
    assert original.split(b"\xff\xda", 1)[1] == changed.split(b"\xff\xda", 1)[1]
