"""WRIVA-CVGL prediction files: ``<pred_dir>/<stem>.json`` per ground image.

Each file holds ``lat``, ``lon`` (WGS84 degrees, float64), ``heading`` and ``pitch`` (degrees) always
-- the organisers' scorer zeroes the whole geo score when any file lacks them -- plus our own keys
``confidence`` (0..1) and ``status`` (how the estimate was obtained; stages document their values).
A prediction made from simulated hypotheses (the ``simulated`` backend, which draws them from the
truth) carries ``SIMULATION_LABEL`` at the end of its status, wherever it was written.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from satsfm.errors import SatsfmError
from satsfm.geo.angles import wrap_deg
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.io.jsonfile import json_number, read_json_object, write_json

HeadingConvention = Literal["true", "scorer"]
"""How written headings are measured.

``"true"``: azimuth from true north (the default; what a user and our own metric expect).
``"scorer"``: true azimuth plus the UTM meridian convergence at the camera, which is what the
organisers' scorer computes from reference omega/phi/kappa (it reads them as UTM-grid based), so a
heading written this way is scored without the 1-2 deg convergence bias.
"""


SIMULATION_LABEL = " [SIMULATED from reference/]"


def labelled_status(status: str, simulation: bool) -> str:
    """``status`` with ``SIMULATION_LABEL`` when the estimate came from a simulation."""
    return status + SIMULATION_LABEL if simulation and not status.endswith(SIMULATION_LABEL) else status


def status_kind(status: str | None) -> str:
    """A status without its simulation label (``aligned``, ``crossview-fallback: ...``); "" for none."""
    return (status or "").removesuffix(SIMULATION_LABEL)


@dataclass(frozen=True)
class Prediction:
    """One image's predicted geo-pose as written in a WRIVA-CVGL submission."""

    stem: str
    lat_deg: float
    lon_deg: float
    heading_deg: float | None
    pitch_deg: float | None
    confidence: float | None = None
    status: str | None = None

    @property
    def simulated(self) -> bool:
        return (self.status or "").endswith(SIMULATION_LABEL)


def submission_heading_deg(
    true_heading_deg: float, lat_deg: float, lon_deg: float, convention: HeadingConvention
) -> float:
    """A true heading expressed in a :data:`HeadingConvention`, wrapped to [-180, 180)."""
    if convention == "true":
        return float(wrap_deg(true_heading_deg))
    if convention == "scorer":
        from satsfm.geo.utm import meridian_convergence_deg, utm_crs_for

        gamma_deg = meridian_convergence_deg(utm_crs_for(lat_deg, lon_deg), lat_deg, lon_deg)
        return float(wrap_deg(true_heading_deg + gamma_deg))
    raise ValueError(f"unknown heading convention {convention!r} (expected 'true' or 'scorer')")


def prediction_from_pose(
    stem: str,
    lat_deg: float,
    lon_deg: float,
    cam_from_enu: np.ndarray,
    *,
    confidence: float,
    status: str,
    heading_convention: HeadingConvention = "true",
) -> Prediction:
    """The prediction of a camera at ``(lat, lon)`` with OpenCV rotation ``cam_from_enu``."""
    heading_deg, pitch_deg, _ = heading_pitch_roll_from_cam_from_enu(cam_from_enu)
    return Prediction(
        stem=stem,
        lat_deg=float(lat_deg),
        lon_deg=float(lon_deg),
        heading_deg=submission_heading_deg(heading_deg, lat_deg, lon_deg, heading_convention),
        pitch_deg=pitch_deg,
        confidence=float(confidence),
        status=status,
    )


def write_prediction(pred_dir: str | Path, pred: Prediction) -> Path:
    """Write ``<pred_dir>/<stem>.json``; heading and pitch are required (see module docstring)."""
    if pred.heading_deg is None or pred.pitch_deg is None:
        raise ValueError(f"prediction {pred.stem}: heading and pitch must be written (the scorer needs both)")
    data: dict[str, object] = {
        "lat": float(pred.lat_deg),
        "lon": float(pred.lon_deg),
        "heading": float(wrap_deg(pred.heading_deg)),
        "pitch": float(pred.pitch_deg),
    }
    if pred.confidence is not None:
        data["confidence"] = float(pred.confidence)
    if pred.status is not None:
        data["status"] = pred.status
    return write_json(Path(pred_dir) / f"{pred.stem}.json", data)


def read_prediction(path: str | Path) -> Prediction:
    """Read one prediction file (``heading``/``pitch``/``confidence``/``status`` may be absent)."""
    path = Path(path)
    data = read_json_object(path)
    missing = [k for k in ("lat", "lon") if k not in data]
    if missing:
        raise SatsfmError(f"prediction {path} lacks {' and '.join(missing)}")
    lat, lon, heading, pitch, confidence = (
        json_number(data.get(k), f"{path}: {k}") for k in ("lat", "lon", "heading", "pitch", "confidence")
    )
    if lat is None or lon is None:
        raise SatsfmError(f"prediction {path} has a null lat or lon")
    status = data.get("status")
    return Prediction(path.stem, lat, lon, heading, pitch, confidence, None if status is None else str(status))


def read_predictions(pred_dir: str | Path) -> dict[str, Prediction]:
    """All ``*.json`` predictions in a folder, keyed by stem."""
    pred_dir = Path(pred_dir)
    if not pred_dir.is_dir():
        raise SatsfmError(f"prediction folder not found: {pred_dir}")
    return {p.stem: read_prediction(p) for p in sorted(pred_dir.glob("*.json"))}
