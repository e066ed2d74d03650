"""Per-image cross-view pose hypotheses: the artifact ``OUT/crossview/hypotheses.json`` and the top-1
WRIVA-CVGL predictions ``OUT/crossview/submission/<site>/<stem>.json``.

A hypothesis is a 3-DoF ground pose: east/north metres in the site's local ENU frame (its origin is
stored in the file), its lat/lon, a true heading, a score (higher is better; backends say how it is
scaled), the satellite cell it came from and the backend that made it; an ``ensemble``'s also carry
their calibrated probability. A position-only hypothesis (the ``gps`` source: a phone's fix) has no
heading and states its uncertainty. Hypotheses are ranked best first; pooled sources (``classical+gps``)
keep each source's ranking, one after the other; an ``ensemble``'s are ranked by their probability.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from satsfm.errors import SatsfmError
from satsfm.geo.enu import LocalEnu
from satsfm.geo.orientation import cam_from_enu_from_heading_pitch_roll
from satsfm.io.jsonfile import read_json_object, write_json
from satsfm.io.submission import labelled_status, prediction_from_pose, write_prediction

HYPOTHESES_VERSION = 1
FALLBACK_BACKEND = "fallback"
"""The backend name of a stand-in hypothesis for an image its backend could not localise (the site's
centre): written so that every image has a prediction, never a vote in the consensus."""


@dataclass(frozen=True)
class Hypothesis:
    east_m: float
    north_m: float
    lat_deg: float
    lon_deg: float
    heading_deg: float | None
    """True heading, clockwise from north; None for a position-only hypothesis."""
    score: float
    cell_id: str
    """The satellite cell it came from; "" for one that came from no cell (``gps``)."""
    backend: str
    sigma_m: float = 0.0
    """Stated 1-sigma horizontal uncertainty, metres; 0: none stated (cross-view backends)."""
    probability: float | None = None
    """Its calibrated chance of lying within 5 m of the camera (the ``ensemble``: its backend's ``score``
    through ``satsfm calibrate``'s calibration); None: not calibrated."""


@dataclass(frozen=True)
class ImageHypotheses:
    """One image's ranked hypotheses; ``status`` says how they were obtained (e.g. ``fallback: ...``)."""

    stem: str
    hypotheses: tuple[Hypothesis, ...]
    pitch_deg: float = 0.0
    status: str = "ok"
    confidence: float = 0.0
    """How much the top-1 can be trusted, 0..1 (backend-specific; written as the prediction's confidence)."""

    @property
    def top(self) -> Hypothesis | None:
        return self.hypotheses[0] if self.hypotheses else None

    def to_dict(self) -> dict:
        """As ``hypotheses.json`` holds it under its stem (``from_dict`` reads it back)."""
        return {"status": self.status, "pitch_deg": self.pitch_deg, "confidence": self.confidence,
                "hypotheses": [asdict(h) for h in self.hypotheses]}  # fmt: skip

    @classmethod
    def from_dict(cls, stem: str, data: Mapping) -> ImageHypotheses:
        return cls(stem, tuple(Hypothesis(**h) for h in data["hypotheses"]), data["pitch_deg"], data["status"],
                   data["confidence"])  # fmt: skip

    def cam_from_enu(self, k: int = 0) -> np.ndarray:
        """The camera rotation hypothesis ``k`` (default the top-1) stands for: its heading (north for a
        position-only one, whose status says the heading is unknown), the image's pitch, no roll."""
        heading = self.hypotheses[k].heading_deg
        return cam_from_enu_from_heading_pitch_roll(0.0 if heading is None else heading, self.pitch_deg, 0.0)


@dataclass(frozen=True)
class HypothesisSet:
    site: str
    frame: LocalEnu
    backend: str
    images: Mapping[str, ImageHypotheses]
    meta: dict = field(default_factory=dict)
    """Backend settings and notes (a simulation says so here)."""

    @property
    def simulation(self) -> bool:
        """Whether a simulation made them (the ``simulated`` backend: drawn from the truth)."""
        return bool(self.meta.get("simulation"))

    def to_dict(self) -> dict:
        return {
            "version": HYPOTHESES_VERSION,
            "site": self.site,
            "frame": self.frame.to_dict(),
            "backend": self.backend,
            "meta": self.meta,
            "images": {stem: im.to_dict() for stem, im in sorted(self.images.items())},
        }


def write_hypotheses(path: str | Path, hyps: HypothesisSet) -> Path:
    return write_json(path, hyps.to_dict())


def read_hypotheses(path: str | Path) -> HypothesisSet:
    data = read_json_object(path)
    if data.get("version") != HYPOTHESES_VERSION:
        raise SatsfmError(f"{path}: not a satsfm hypothesis file of version {HYPOTHESES_VERSION}")
    images = {stem: ImageHypotheses.from_dict(stem, im) for stem, im in data["images"].items()}
    return HypothesisSet(data["site"], LocalEnu.from_dict(data["frame"]), data["backend"], images, data["meta"])


def write_top1_submission(pred_dir: str | Path, hyps: HypothesisSet) -> list[Path]:
    """Each image's top-1 hypothesis as a WRIVA-CVGL prediction; every image has one (a backend that
    cannot localise an image gives it a fallback hypothesis and says so in its status)."""
    paths = []
    for stem, im in sorted(hyps.images.items()):
        top = im.top
        if top is None:
            raise SatsfmError(f"image {stem} has no cross-view hypothesis, not even a fallback")
        status = f"crossview-{hyps.backend}" + ("" if im.status == "ok" else f" {im.status}")
        status = labelled_status(status, hyps.simulation)
        pred = prediction_from_pose(stem, top.lat_deg, top.lon_deg, im.cam_from_enu(), confidence=im.confidence,
                                    status=status)  # fmt: skip
        paths.append(write_prediction(pred_dir, pred))
    return paths
