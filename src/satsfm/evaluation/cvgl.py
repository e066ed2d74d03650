"""The WRIVA-CVGL challenge metric, implemented from its published description.

Per image, the horizontal error is the Euclidean distance between predicted and reference positions
in a local ENU frame about the first reference (images sorted by stem), with every altitude set to 0
(so it is the chord on the ellipsoid surface). The score is the 90th percentile of these errors
(``numpy.percentile``, linear interpolation). Heading error per image is
``sqrt(dyaw^2 + dpitch^2)`` with ``dyaw`` wrapped to [-180, 180) -- the organisers do not wrap, which
turns a 2 deg miss across +-180 into 358 deg. The reference yaw/pitch are those of the optical axis
from omega/phi/kappa, expressed in the same heading convention as the predictions.

A reference image without a prediction is *missing*: it is counted and listed, left out of the
percentiles and median, and counts as a miss in ``fraction_within_5m`` (whose denominator is every
reference image).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from satsfm.errors import SatsfmError
from satsfm.geo.angles import angle_diff_deg
from satsfm.geo.enu import LocalEnu
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.io.site import load_site
from satsfm.io.submission import HeadingConvention, Prediction, read_predictions, submission_heading_deg
from satsfm.io.wriva import WrivaExtrinsics

log = logging.getLogger(__name__)

WITHIN_M = 5.0


@dataclass(frozen=True)
class ImageScore:
    stem: str
    error_m: float | None  # None when the prediction is missing
    heading_error_deg: float | None  # None when missing or either side has no orientation


@dataclass(frozen=True)
class CvglScore:
    """The challenge metric on one site (errors in metres, angles in degrees)."""

    site: str
    n_reference: int
    n_scored: int
    missing: tuple[str, ...]
    p90_error_m: float | None
    median_error_m: float | None
    fraction_within_5m: float
    n_heading_scored: int
    p90_heading_error_deg: float | None
    median_heading_error_deg: float | None
    per_image: tuple[ImageScore, ...]
    n_simulated: int = 0
    """Predictions labelled as made from a simulation (``io.submission.SIMULATION_LABEL``)."""

    @property
    def scorer_key(self) -> str:
        """The leaderboard column the organisers derive from the site name (e.g. ``dev-001-geo-rmse-se90``)."""
        return "-".join(self.site.split("-")[2:4]).lower() + "-geo-rmse-se90"

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["missing"] = list(self.missing)
        data["per_image"] = [asdict(s) for s in self.per_image]
        data["scorer_key"] = self.scorer_key
        return data


def _reference_heading_pitch(ext: WrivaExtrinsics, convention: HeadingConvention) -> tuple[float, float]:
    heading_deg, pitch_deg, _ = heading_pitch_roll_from_cam_from_enu(ext.cam_from_enu("enu"))
    return submission_heading_deg(heading_deg, ext.lat_deg, ext.lon_deg, convention), pitch_deg


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def score_predictions(
    site: str,
    references: Mapping[str, WrivaExtrinsics],
    predictions: Mapping[str, Prediction],
    *,
    heading_convention: HeadingConvention = "true",
) -> CvglScore:
    """Score predictions against reference extrinsics, both keyed by image stem (module docstring)."""
    stems = sorted(references)
    if not stems:
        raise ValueError(f"site {site}: no reference positions to score against")
    first = references[stems[0]]
    frame = LocalEnu(first.lat_deg, first.lon_deg, 0.0)
    per_image = []
    for stem in stems:
        ref = references[stem]
        pred = predictions.get(stem)
        if pred is None:
            per_image.append(ImageScore(stem, None, None))
            continue
        enu = frame.enu_from_lla([ref.lat_deg, pred.lat_deg], [ref.lon_deg, pred.lon_deg], 0.0)
        error_m = float(np.linalg.norm(enu[1] - enu[0]))
        heading_error = None
        if ref.has_orientation and pred.heading_deg is not None and pred.pitch_deg is not None:
            ref_heading, ref_pitch = _reference_heading_pitch(ref, heading_convention)
            d_yaw = float(angle_diff_deg(pred.heading_deg, ref_heading))
            heading_error = float(np.hypot(d_yaw, pred.pitch_deg - ref_pitch))
        per_image.append(ImageScore(stem, error_m, heading_error))

    errors = [s.error_m for s in per_image if s.error_m is not None]
    heading_errors = [s.heading_error_deg for s in per_image if s.heading_error_deg is not None]
    return CvglScore(
        site=site,
        n_reference=len(stems),
        n_scored=len(errors),
        missing=tuple(s.stem for s in per_image if s.error_m is None),
        p90_error_m=_percentile(errors, 90),
        median_error_m=_percentile(errors, 50),
        fraction_within_5m=sum(e <= WITHIN_M for e in errors) / len(stems),
        n_heading_scored=len(heading_errors),
        p90_heading_error_deg=_percentile(heading_errors, 90),
        median_heading_error_deg=_percentile(heading_errors, 50),
        per_image=tuple(per_image),
        n_simulated=sum(predictions[s].simulated for s in stems if s in predictions),
    )


def score_site_if_reference(site_dir: str | Path, pred_dir: str | Path) -> CvglScore | None:
    """:func:`score_site`, when the site has reference metadata to score against; else None."""
    return score_site(site_dir, pred_dir) if load_site(site_dir).reference_paths else None


def score_site(
    site_dir: str | Path, pred_dir: str | Path, *, heading_convention: HeadingConvention = "true"
) -> CvglScore:
    """Score a prediction folder against a site's reference metadata.

    ``pred_dir`` is the folder of ``<stem>.json`` files, or a folder holding ``<site name>/`` with them
    (a submission root).
    """
    site = load_site(site_dir)
    references = site.reference_extrinsics()
    if not references:
        raise SatsfmError(f"site {site.root} has no reference metadata with lat/lon to score against")
    pred_dir = Path(pred_dir)
    if (pred_dir / site.name).is_dir():
        pred_dir = pred_dir / site.name
    predictions = read_predictions(pred_dir)
    unknown = sorted(set(predictions) - set(references))
    if unknown:
        log.warning("%d predictions have no reference and are ignored (first: %s)", len(unknown), unknown[0])
    return score_predictions(site.name, references, predictions, heading_convention=heading_convention)
