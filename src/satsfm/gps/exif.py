"""A photo's GPS fix from its EXIF GPS IFD, and the IFD that writes one (the generator, tests).

Tags read (EXIF 2.3): ``GPSLatitude``/``GPSLongitude`` (one to three rationals: degrees, minutes,
seconds) with their refs (``N``/``S``, ``E``/``W``), ``GPSAltitude`` with ``GPSAltitudeRef`` (1: below
sea level), ``GPSHPositioningError`` (metres), ``GPSDOP``, ``GPSImgDirection`` with its ref (``T``
true; a magnetic ``M`` one is left out: the declination is not known here). A fix outside
[-90, 90] x [-180, 180], at exactly (0, 0) (an unset receiver) or with an unreadable value is no fix,
with a note saying why.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

from PIL import Image
from PIL.TiffImagePlugin import IFDRational

from satsfm.camera.exif import exif_number, exif_text

TAG_GPS_IFD = 0x8825
GPS_VERSION, LAT_REF, LAT, LON_REF, LON, ALT_REF, ALT = 0, 1, 2, 3, 4, 5, 6
DOP, DIRECTION_REF, DIRECTION, H_POSITIONING_ERROR = 11, 16, 17, 31


@dataclass(frozen=True)
class GpsFix:
    """What a photo's EXIF says about where it was taken (WGS84 degrees, metres)."""

    lat_deg: float
    lon_deg: float
    alt_m: float | None = None
    h_error_m: float | None = None
    """``GPSHPositioningError``: the receiver's horizontal error, metres."""
    dop: float | None = None
    """``GPSDOP``: the dilution of precision (phones write an accuracy in metres here)."""
    heading_deg: float | None = None
    """``GPSImgDirection`` when it is a true heading, clockwise from north."""


def _degrees(value: object) -> float | None:
    """Degrees from one to three rationals (degrees, minutes, seconds)."""
    parts = value if isinstance(value, Sequence) and not isinstance(value, (str, bytes)) else (value,)
    values = [exif_number(v) for v in parts]
    numbers = [v for v in values if v is not None and v >= 0]
    if not 1 <= len(values) <= 3 or len(numbers) != len(values):
        return None
    return float(sum(v / 60.0**k for k, v in enumerate(numbers)))


def _ref(value: object) -> str:
    return (exif_text(value) or "").upper()


def read_gps(image: object) -> tuple[GpsFix | None, str]:
    """The GPS fix of an opened ``PIL.Image.Image``: ``(fix or None, note)``, the note saying what was
    used or why there is none."""
    gps = image.getexif().get_ifd(TAG_GPS_IFD)  # type: ignore[attr-defined]
    if LAT not in gps or LON not in gps:
        return None, "no GPS position in its EXIF"
    lat, lon = _degrees(gps.get(LAT)), _degrees(gps.get(LON))
    if lat is None or lon is None:
        return None, "EXIF GPS position unreadable"
    lat *= -1.0 if _ref(gps.get(LAT_REF)) == "S" else 1.0
    lon *= -1.0 if _ref(gps.get(LON_REF)) == "W" else 1.0
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        return None, f"EXIF GPS position {lat:.6f}, {lon:.6f} is not on the globe"
    if lat == 0.0 and lon == 0.0:
        return None, "EXIF GPS position is exactly 0, 0 (an unset receiver)"
    alt = exif_number(gps.get(ALT))
    if alt is not None and gps.get(ALT_REF) in (1, b"\x01"):  # below sea level
        alt = -alt
    h_error = exif_number(gps.get(H_POSITIONING_ERROR))
    dop = exif_number(gps.get(DOP))
    direction = exif_number(gps.get(DIRECTION))
    direction_ref = _ref(gps.get(DIRECTION_REF))
    heading = None
    note = "EXIF GPS"
    if direction is not None and direction_ref in ("T", ""):
        heading = float((direction + 180.0) % 360.0 - 180.0)
    elif direction is not None:
        note += " (its magnetic GPSImgDirection left out)"
    return GpsFix(lat, lon, alt, h_error if h_error and h_error > 0 else None, dop if dop and dop > 0 else None,
                  heading), note  # fmt: skip


def _rational(value: float, denominator: int) -> IFDRational:
    fraction = Fraction(value).limit_denominator(denominator)
    return IFDRational(fraction.numerator, fraction.denominator)


def gps_ifd(fix: GpsFix) -> dict[int, object]:
    """The GPS IFD of a fix as EXIF writes it (degrees, minutes, seconds as rationals; refs), for
    ``PIL.Image.Exif``'s ``TAG_GPS_IFD``."""

    def dms(value: float) -> tuple[IFDRational, ...]:
        degrees = int(abs(value))
        minutes = int((abs(value) - degrees) * 60.0)
        seconds = (abs(value) - degrees - minutes / 60.0) * 3600.0
        return IFDRational(degrees, 1), IFDRational(minutes, 1), _rational(seconds, 10000)

    ifd: dict[int, object] = {GPS_VERSION: b"\x02\x03\x00\x00", LAT_REF: "N" if fix.lat_deg >= 0 else "S",
                              LAT: dms(fix.lat_deg), LON_REF: "E" if fix.lon_deg >= 0 else "W",
                              LON: dms(fix.lon_deg)}  # fmt: skip
    if fix.alt_m is not None:
        ifd[ALT_REF], ifd[ALT] = (0 if fix.alt_m >= 0 else 1), _rational(abs(fix.alt_m), 100)
    if fix.h_error_m is not None:
        ifd[H_POSITIONING_ERROR] = _rational(fix.h_error_m, 100)
    if fix.dop is not None:
        ifd[DOP] = _rational(fix.dop, 100)
    if fix.heading_deg is not None:
        ifd[DIRECTION_REF], ifd[DIRECTION] = "T", _rational(fix.heading_deg % 360.0, 100)
    return ifd


def with_fix(jpeg: bytes, fix: GpsFix) -> bytes:
    """A JPEG file's bytes with its EXIF GPS IFD replaced by ``fix`` (its other tags and its image data
    untouched)."""
    with Image.open(io.BytesIO(jpeg)) as image:
        exif = image.getexif()
    exif.get_ifd(TAG_GPS_IFD).update(gps_ifd(fix))
    return replace_exif(jpeg, exif.tobytes())


def replace_exif(jpeg: bytes, exif: bytes) -> bytes:
    """A JPEG file's bytes with its EXIF segment (APP1 ``Exif``) replaced by ``exif`` (as
    ``PIL.Image.Exif.tobytes()`` gives it), the image data untouched: a real photo's fix can be changed
    without re-encoding it."""
    if jpeg[:2] != b"\xff\xd8":
        raise ValueError("not a JPEG file")
    segments, i = [], 2
    while i + 4 <= len(jpeg) and jpeg[i] == 0xFF and jpeg[i + 1] != 0xDA:  # up to the start of scan
        end = i + 2 + int.from_bytes(jpeg[i + 2 : i + 4], "big")
        if not (jpeg[i + 1] == 0xE1 and jpeg[i + 4 : i + 10] == b"Exif\x00\x00"):
            segments.append(jpeg[i:end])
        i = end
    app1 = b"\xff\xe1" + (len(exif) + 2).to_bytes(2, "big") + exif
    return b"\xff\xd8" + app1 + b"".join(segments) + jpeg[i:]
