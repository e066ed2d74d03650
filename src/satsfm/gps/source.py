"""The ``gps`` hypothesis source: one position-only hypothesis per image from its EXIF GPS fix.

A fix's 1-sigma horizontal uncertainty is its ``GPSHPositioningError``, else ``dop_sigma_m`` times its
``GPSDOP`` (phones write an accuracy in metres there, and OpenSfM reads it so), else
``default_sigma_m``. Its heading is the fix's true ``GPSImgDirection`` when it has one, else none. An
image without a usable fix gets no ``gps`` hypothesis (and, when nothing else localises it, the site's
centre as a flagged fallback that casts no vote). The prediction's confidence of a fix is the chance
that it lies within ``confidence_within_m`` if its stated uncertainty is right.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from satsfm.crossview.hypotheses import FALLBACK_BACKEND, Hypothesis, ImageHypotheses
from satsfm.errors import SatsfmError
from satsfm.geo.enu import LocalEnu
from satsfm.gps.exif import GpsFix, read_gps

GPS_BACKEND = "gps"


@dataclass(frozen=True)
class GpsConfig:
    """How a photo's EXIF GPS becomes a hypothesis (module docstring)."""

    default_sigma_m: float = 15.0
    """1-sigma horizontal uncertainty of a fix that states none, metres."""
    dop_sigma_m: float = 1.0
    """1-sigma horizontal uncertainty per unit of ``GPSDOP``, metres."""
    confidence_within_m: float = 5.0
    """A fix's confidence: the chance that it lies within this many metres."""

    def validated(self) -> GpsConfig:
        if not (self.default_sigma_m > 0 and self.dop_sigma_m > 0 and self.confidence_within_m > 0):
            raise SatsfmError("gps: default_sigma_m, dop_sigma_m and confidence_within_m must be > 0")
        return self


def read_fixes(image_paths: Sequence[Path]) -> tuple[dict[str, GpsFix], dict[str, str]]:
    """Each image's EXIF GPS fix by stem, and for every image a note (what was used, or why none)."""
    from PIL import Image

    fixes: dict[str, GpsFix] = {}
    notes: dict[str, str] = {}
    for path in image_paths:
        try:
            with Image.open(path) as image:
                fix, notes[path.stem] = read_gps(image)
        except OSError:
            fix, notes[path.stem] = None, "image unreadable"
        if fix is not None:
            fixes[path.stem] = fix
    return fixes, notes


def sigma_m(fix: GpsFix, conf: GpsConfig) -> tuple[float, str]:
    """A fix's 1-sigma horizontal uncertainty, metres, and where it came from."""
    if fix.h_error_m is not None:
        return fix.h_error_m, "GPSHPositioningError"
    if fix.dop is not None:
        return conf.dop_sigma_m * fix.dop, "GPSDOP"
    return conf.default_sigma_m, "default"


def frame_of_fixes(fixes: Mapping[str, GpsFix]) -> LocalEnu:
    """A local ENU frame at the fixes' median position (an outlier does not move it), its height the
    median altitude where fixes have one (else 0)."""
    if not fixes:
        raise SatsfmError("no image has an EXIF GPS fix: nothing to place the site by")
    lat = np.median([f.lat_deg for f in fixes.values()])
    lon = np.median([f.lon_deg for f in fixes.values()])
    alts = [f.alt_m for f in fixes.values() if f.alt_m is not None]
    return LocalEnu(float(lat), float(lon), float(np.median(alts)) if alts else 0.0)


def gps_hypotheses(stems: Sequence[str], fixes: Mapping[str, GpsFix], notes: Mapping[str, str], frame: LocalEnu,
                   conf: GpsConfig) -> dict[str, ImageHypotheses]:  # fmt: skip
    """Per stem, its fix as one position-only hypothesis in ``frame``, or (no fix) a fallback at the
    frame's origin that casts no vote."""
    out = {}
    for stem in stems:
        fix = fixes.get(stem)
        if fix is None:
            lat, lon, _ = frame.lla_from_enu([0.0, 0.0, 0.0])
            centre = Hypothesis(0.0, 0.0, float(lat), float(lon), None, -1.0, "", FALLBACK_BACKEND)
            out[stem] = ImageHypotheses(stem, (centre,), 0.0, f"fallback: {notes.get(stem, 'no GPS')}, site centre")
            continue
        sigma, source = sigma_m(fix, conf)
        east, north, _ = frame.enu_from_lla(fix.lat_deg, fix.lon_deg, frame.origin_alt_m)
        hyp = Hypothesis(float(east), float(north), fix.lat_deg, fix.lon_deg, fix.heading_deg, 1.0 / sigma, "",
                         GPS_BACKEND, sigma)  # fmt: skip
        confidence = 1.0 - float(np.exp(-0.5 * (conf.confidence_within_m / sigma) ** 2))
        heading = "" if fix.heading_deg is not None else ", heading unknown"
        status = f"gps: {notes[stem]}, sigma {sigma:.1f} m ({source}){heading}"
        out[stem] = ImageHypotheses(stem, (hyp,), 0.0, status, confidence)
    return out


def pooled(satellite: Mapping[str, ImageHypotheses], gps: Mapping[str, ImageHypotheses]) -> dict[str, ImageHypotheses]:
    """Each image's cross-view hypotheses followed by its ``gps`` one; the fix first where the cross-view
    backend had only a fallback. Status and confidence are the cross-view backend's, unless the fix
    leads."""
    out = {}
    for stem, sat in satellite.items():
        fix = [h for h in gps[stem].hypotheses if h.backend == GPS_BACKEND]
        if not fix:
            out[stem] = sat
        elif sat.status.startswith("fallback"):
            status = f"{gps[stem].status}; cross-view {sat.status}"
            out[stem] = ImageHypotheses(stem, (*fix, *sat.hypotheses), sat.pitch_deg, status, gps[stem].confidence)
        else:
            out[stem] = ImageHypotheses(stem, (*sat.hypotheses, *fix), sat.pitch_deg, sat.status, sat.confidence)
    return out
