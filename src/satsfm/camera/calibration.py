"""A user's calibration file (``--calibration FILE``): intrinsics used as given, per image or per device.

JSON::

    {
      "cameras": {
        "phone-a": {"fx": 520.0, "fy": 520.0, "cx": 319.5, "cy": 239.5, "k1": -0.05, "k2": 0.01,
                    "columns": 640, "rows": 480, "make": "Acme", "model": "P1"}
      },
      "images": {
        "IMG_0001": "phone-a",
        "IMG_0002": {"fx": 1510.0, "cx": 1007.5, "cy": 755.5, "columns": 2016, "rows": 1512},
        "IMG_0003": {"intrinsics": {"fx": 1510.0, "cx": 1007.5, "cy": 755.5}}
      }
    }

Intrinsics follow the WRIVA schema (``fx, fy, cx, cy, k1, k2, k3, p1, p2, columns, rows``; OpenCV's pixel
convention and distortion form, ``docs/conventions.md``); a WRIVA metadata object's ``intrinsics`` is
accepted as it stands. An image gets its own entry (by stem; a name of ``cameras`` or intrinsics), else
the camera whose ``make`` and ``model`` equal its EXIF's (case-insensitive), else nothing from here.
Intrinsics of another resolution with the same aspect are scaled to the image.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from satsfm.errors import SatsfmError
from satsfm.io.jsonfile import read_json_object
from satsfm.io.wriva import WrivaIntrinsics, intrinsics_from_dict


@dataclass(frozen=True)
class Calibration:
    """The calibrations a file states: per image stem, and per lower-case (make, model)."""

    path: Path
    images: Mapping[str, WrivaIntrinsics]
    devices: Mapping[tuple[str, str], WrivaIntrinsics]

    def for_image(self, stem: str, device: tuple[str, str] | None) -> WrivaIntrinsics | None:
        if stem in self.images:
            return self.images[stem]
        if device is not None:
            return self.devices.get((device[0].lower(), device[1].lower()))
        return None


def _intrinsics(entry: Any, where: str) -> WrivaIntrinsics:
    if not isinstance(entry, Mapping):
        raise SatsfmError(f"{where}: expected an object of intrinsics, got {entry!r}")
    if isinstance(entry.get("intrinsics"), Mapping):
        entry = entry["intrinsics"]
    k = intrinsics_from_dict(entry, where)
    if k is None:
        raise SatsfmError(f"{where}: intrinsics need fx and the principal point (cx, cy, or columns and rows)")
    if k.fx <= 0 or k.fy <= 0:
        raise SatsfmError(f"{where}: focal lengths must be positive, got fx {k.fx:g}, fy {k.fy:g}")
    if (k.width is not None and k.width <= 0) or (k.height is not None and k.height <= 0):
        raise SatsfmError(f"{where}: columns and rows must be positive")
    return k


def read_calibration(path: str | Path, stems: Collection[str]) -> Calibration:
    """Read and check a calibration file against a site's image ``stems``; every fault a one-line
    :class:`SatsfmError` (an unknown stem or camera name, missing or non-numeric fields)."""
    path = Path(path)
    data = read_json_object(path)
    unknown_keys = sorted(set(data) - {"cameras", "images"})
    if unknown_keys or not data:
        got = ", ".join(unknown_keys) or "nothing"
        raise SatsfmError(f'calibration {path}: expected "cameras" and/or "images", got {got}')
    cameras_raw = data.get("cameras", {})
    images_raw = data.get("images", {})
    for key, value in (("cameras", cameras_raw), ("images", images_raw)):
        if not isinstance(value, Mapping):
            raise SatsfmError(f'calibration {path}: "{key}" must be an object by name')
    cameras = {name: _intrinsics(entry, f"calibration {path}: cameras.{name}") for name, entry in cameras_raw.items()}
    devices: dict[tuple[str, str], WrivaIntrinsics] = {}
    for name, entry in cameras_raw.items():
        make, model = entry.get("make"), entry.get("model")
        if make is not None or model is not None:
            devices[(str(make or "").strip().lower(), str(model or "").strip().lower())] = cameras[name]
    known = set(stems)
    missing = sorted(set(images_raw) - known)
    if missing:
        more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
        raise SatsfmError(f"calibration {path}: image {missing[0]!r}{more} is not in the site")
    images: dict[str, WrivaIntrinsics] = {}
    for stem, entry in images_raw.items():
        if isinstance(entry, str):
            if entry not in cameras:
                raise SatsfmError(f"calibration {path}: images.{stem} names camera {entry!r}, which \"cameras\" "
                                  "does not hold")  # fmt: skip
            images[stem] = cameras[entry]
        else:
            images[stem] = _intrinsics(entry, f"calibration {path}: images.{stem}")
    return Calibration(path, images, devices)


def fitted_to(k: WrivaIntrinsics, width: int, height: int, where: str) -> WrivaIntrinsics:
    """``k`` for an image of ``width`` x ``height`` px: as it is, or scaled when only the resolution
    differs; a :class:`SatsfmError` when the aspect differs (another camera, or a crop)."""
    if k.width is None or k.height is None or (k.width, k.height) == (width, height):
        return k.scaled_to(width, height)
    if abs(width / k.width - height / k.height) > 0.005 * width / k.width:
        raise SatsfmError(f"{where}: calibrated for {k.width}x{k.height} px, the image is {width}x{height} px")
    return k.scaled_to(width, height)
