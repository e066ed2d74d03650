"""Each image's camera before SfM: the user's calibration, else the EXIF focal length as a prior, else none.

A calibrated camera is used as given (SfM keeps it fixed). An EXIF prior is a pinhole camera with the
principal point at the centre, which SfM refines per device (``satsfm.sfm``). An image with neither is
left to SfM's self-calibration and, when SfM does not register it, to the cross-view matcher's field-of-
view search. Images are read as their pixels are stored: an EXIF ``Orientation`` other than 1 is noted.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from satsfm.camera.calibration import Calibration, fitted_to, read_calibration
from satsfm.camera.exif import ExifCamera, exif_camera, focal_px_from_exif
from satsfm.io.site import Site
from satsfm.io.wriva import WrivaIntrinsics

log = logging.getLogger(__name__)

CALIBRATED = "calibration"
NO_PRIOR = "none"


@dataclass(frozen=True)
class ImageCamera:
    """What inference knows of one image's camera before SfM."""

    name: str
    """File name in the site's image folder."""
    size: tuple[int, int]
    """(width, height) px, as the pixels are stored."""
    exif: ExifCamera
    intrinsics: WrivaIntrinsics | None
    """The calibration, or the EXIF prior (pinhole, principal point at the centre); None without either."""
    source: str
    """``calibration``, ``exif-35mm``, ``exif-focal-plane``, ``exif-sensor-table`` or ``none``."""
    notes: tuple[str, ...] = ()

    @property
    def calibrated(self) -> bool:
        return self.source == CALIBRATED


def centred_pinhole(focal_px: float, width: int, height: int) -> WrivaIntrinsics:
    """A pinhole camera with square pixels and the principal point at the image centre (OpenCV pixels)."""
    return WrivaIntrinsics(focal_px, focal_px, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


def image_camera(name: str, size: tuple[int, int], exif: ExifCamera, calibration: Calibration | None) -> ImageCamera:
    """The camera of one image from its EXIF and the calibration file (module docstring)."""
    width, height = size
    notes = []
    if exif.orientation not in (None, 1):
        notes.append(f"EXIF Orientation {exif.orientation}: the pixels are used as stored")
    stem = Path(name).stem
    k = calibration.for_image(stem, exif.device) if calibration is not None else None
    if k is not None:
        where = f"calibration {calibration.path}: {stem}"  # type: ignore[union-attr]
        return ImageCamera(name, size, exif, fitted_to(k, width, height, where), CALIBRATED, tuple(notes))
    focal_px, source, exif_notes = focal_px_from_exif(exif, width, height)
    intrinsics = centred_pinhole(focal_px, width, height) if focal_px is not None else None
    return ImageCamera(name, size, exif, intrinsics, source, tuple(notes + exif_notes))


def read_image_cameras(site: Site, calibration: str | Path | None = None) -> tuple[dict[str, ImageCamera], list[str]]:
    """One pass over a site's images: the camera of each that decodes (by file name, in the site's order),
    and the names of those that do not. ``calibration``: a calibration file (``satsfm.camera.calibration``)."""
    from PIL import Image

    calib = read_calibration(calibration, site.stems) if calibration is not None else None
    cameras: dict[str, ImageCamera] = {}
    unreadable: list[str] = []
    for path in site.image_paths:
        try:
            with Image.open(path) as im:
                im.load()  # decode all of it: a truncated file fails here, not inside COLMAP
                exif, size = exif_camera(im), im.size
        except (OSError, SyntaxError, ValueError):
            unreadable.append(path.name)
            continue
        cameras[path.name] = image_camera(path.name, size, exif, calib)
    for camera in cameras.values():
        for note in camera.notes:
            log.warning("camera of %s: %s", camera.name, note)
    return cameras, unreadable


def describe_sources(cameras: Mapping[str, ImageCamera]) -> str:
    """``"12 calibration, 40 exif-35mm, 8 none"``: how many images got each source."""
    counts = Counter(c.source for c in cameras.values())
    return ", ".join(f"{n} {source}" for source, n in sorted(counts.items()))
