"""The camera tags of a photo's EXIF, and the focal length in pixels they imply.

Focal length in pixels, in this order (as COLMAP's image reader, with the 35 mm equivalent taken by the
diagonal, as cameras write it):

1. ``FocalLengthIn35mmFilm``: ``f35 * hypot(width, height) / hypot(36, 24)``;
2. ``FocalLength`` (mm) with the sensor width from ``FocalPlaneXResolution`` (pixels per unit of
   ``FocalPlaneResolutionUnit`` at ``PixelXDimension`` pixels across);
3. ``FocalLength`` with the sensor width of the camera's make and model (``SENSOR_WIDTH_MM``).

A value that is missing, zero or implies a horizontal field of view outside ``MIN_HFOV_DEG`` ..
``MAX_HFOV_DEG`` is passed over with a note saying why; when none is usable the image has no prior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_HFOV_DEG = 8.0
MAX_HFOV_DEG = 140.0
"""Horizontal fields of view a pinhole photo can plausibly have (a long telephoto .. a wide phone lens)."""

FULL_FRAME_DIAGONAL_MM = float(np.hypot(36.0, 24.0))

SENSOR_WIDTH_MM = {
    ("canon", "canon eos 5d mark ii"): 36.0,
    ("canon", "canon eos 5d mark iii"): 36.0,
    ("canon", "canon eos 80d"): 22.3,
    ("nikon corporation", "nikon d800"): 35.9,
    ("nikon corporation", "nikon d7500"): 23.5,
    ("sony", "ilce-7m3"): 35.6,
    ("sony", "ilce-6000"): 23.5,
    ("olympus corporation", "e-m10markiii"): 17.3,
}
"""Sensor widths (mm) by lower-case EXIF (Make, Model), for photos whose EXIF has a focal length in mm
and nothing else to scale it by."""

_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 1e-3}  # FocalPlaneResolutionUnit: inch, cm, mm, micrometre

TAG_MAKE, TAG_MODEL, TAG_ORIENTATION, TAG_EXIF_IFD = 271, 272, 274, 0x8769
TAG_DATETIME_ORIGINAL, TAG_FOCAL_LENGTH, TAG_FOCAL_35MM = 36867, 37386, 41989
TAG_FOCAL_PLANE_X_RES, TAG_FOCAL_PLANE_UNIT, TAG_PIXEL_X_DIMENSION = 41486, 41488, 40962


@dataclass(frozen=True)
class ExifCamera:
    """What a photo's EXIF says about the camera that took it (None where a tag is absent or unreadable)."""

    make: str | None = None
    model: str | None = None
    focal_length_mm: float | None = None
    focal_length_35mm: float | None = None
    focal_plane_x_resolution: float | None = None
    """Pixels per ``focal_plane_unit_mm`` across the sensor, at ``pixel_x_dimension`` pixels."""
    focal_plane_unit_mm: float | None = None
    pixel_x_dimension: int | None = None
    orientation: int | None = None
    datetime_original: str | None = None

    @property
    def device(self) -> tuple[str, str] | None:
        """(make, model), stripped, when either is known."""
        if self.make is None and self.model is None:
            return None
        return ((self.make or "").strip(), (self.model or "").strip())


def exif_number(value: object) -> float | None:
    """A number from an EXIF value as Pillow reads it (an ``IFDRational``, an int, a float or a
    (numerator, denominator) pair); None when unreadable or not finite."""
    try:
        number = float(value[0]) / float(value[1]) if isinstance(value, tuple) else float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError, ZeroDivisionError, IndexError):
        return None
    return number if np.isfinite(number) else None


def exif_text(value: object) -> str | None:
    """A text from an EXIF value (str or bytes), stripped of NULs and spaces; None when empty or not text."""
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    if not isinstance(value, str):
        return None
    value = value.strip("\x00 ").strip()
    return value or None


def exif_camera(image: object) -> ExifCamera:
    """The camera tags of an opened ``PIL.Image.Image``."""
    exif = image.getexif()  # type: ignore[attr-defined]
    sub = exif.get_ifd(TAG_EXIF_IFD)
    unit = exif_number(sub.get(TAG_FOCAL_PLANE_UNIT))
    pixel_x = exif_number(sub.get(TAG_PIXEL_X_DIMENSION))
    orientation = exif_number(exif.get(TAG_ORIENTATION))
    return ExifCamera(
        make=exif_text(exif.get(TAG_MAKE)),
        model=exif_text(exif.get(TAG_MODEL)),
        focal_length_mm=exif_number(sub.get(TAG_FOCAL_LENGTH)),
        focal_length_35mm=exif_number(sub.get(TAG_FOCAL_35MM)),
        focal_plane_x_resolution=exif_number(sub.get(TAG_FOCAL_PLANE_X_RES)),
        focal_plane_unit_mm=_UNIT_MM.get(int(unit)) if unit is not None else None,
        pixel_x_dimension=int(pixel_x) if pixel_x is not None and pixel_x > 0 else None,
        orientation=int(orientation) if orientation is not None else None,
        datetime_original=exif_text(sub.get(TAG_DATETIME_ORIGINAL)),
    )


def hfov_deg(focal_px: float, width: int) -> float:
    """Horizontal field of view of a pinhole camera, degrees."""
    return float(np.degrees(2.0 * np.arctan(width / 2.0 / focal_px)))


def focal_px_from_exif(exif: ExifCamera, width: int, height: int) -> tuple[float | None, str, list[str]]:
    """The focal length in pixels of a ``width`` x ``height`` photo from its EXIF (module docstring):
    ``(focal_px or None, source, notes)``, source one of ``exif-35mm``, ``exif-focal-plane``,
    ``exif-sensor-table``, ``none``; the notes say which values were passed over and why."""
    notes: list[str] = []
    candidates: list[tuple[str, str, float | None]] = []
    if exif.focal_length_35mm is not None:
        f35 = exif.focal_length_35mm
        candidates.append(("exif-35mm", f"FocalLengthIn35mmFilm {f35:g} mm",
                           f35 * np.hypot(width, height) / FULL_FRAME_DIAGONAL_MM if f35 > 0 else None))  # fmt: skip
    focal = exif.focal_length_mm
    if focal is not None:
        if exif.focal_plane_x_resolution is not None and exif.focal_plane_unit_mm is not None:
            px_per_mm = exif.focal_plane_x_resolution / exif.focal_plane_unit_mm
            across = exif.pixel_x_dimension or width
            focal_px = focal * px_per_mm * width / across if focal > 0 and px_per_mm > 0 else None
            candidates.append(("exif-focal-plane", f"FocalLength {focal:g} mm with FocalPlaneXResolution", focal_px))
        device = exif.device
        sensor_mm = SENSOR_WIDTH_MM.get((device[0].lower(), device[1].lower())) if device else None
        if sensor_mm is not None:
            candidates.append(("exif-sensor-table", f"FocalLength {focal:g} mm with a {sensor_mm:g} mm sensor",
                               focal / sensor_mm * width if focal > 0 else None))  # fmt: skip
    for source, what, focal_px in candidates:
        if focal_px is None:
            notes.append(f"EXIF {what} ignored (not positive)")
            continue
        fov = hfov_deg(focal_px, width)
        if not MIN_HFOV_DEG <= fov <= MAX_HFOV_DEG:
            notes.append(f"EXIF {what} ignored (a {fov:.1f} deg field of view)")
            continue
        return float(focal_px), source, notes
    if focal is not None and not any(source != "exif-35mm" for source, _, _ in candidates):
        notes.append(f"EXIF FocalLength {focal:g} mm without a sensor width to scale it by")
    return None, "none", notes
