"""Settings of the cross-view stage: the tiling, how many hypotheses, which backend, and each backend's."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from satsfm.crossview.classical.config import ClassicalConfig
from satsfm.crossview.gravity import GravityConfig
from satsfm.errors import SatsfmError
from satsfm.gps.source import GPS_BACKEND, GpsConfig
from satsfm.learned.config import LearnedConfig

BACKENDS = ("classical", "learned", "ensemble", "simulated")
"""The cross-view backends (matching against the satellite); each may be pooled with ``gps``."""
ENSEMBLE_PARTS = ("classical", "learned")
"""The backends the ``ensemble`` pools."""


@dataclass(frozen=True)
class SimulatedConfig:
    """The noise model of the simulated backend (``satsfm.crossview.simulated``)."""

    outlier_rate: float = 0.2
    """Probability that an image's top-1 is a uniform outlier (east, north, heading uniform)."""
    doppel_rate: float = 0.0
    """Probability that it is a look-alike-place outlier (the truth moved by the site's look-alike motion)."""
    sigma_m: float = 3.0
    """Position noise of the true hypotheses, per axis, metres."""
    sigma_deg: float = 5.0
    """Heading noise of the true hypotheses, degrees."""
    topk_recall: float = 0.5
    """Probability that an image whose top-1 is an outlier has the (noised) truth at a lower rank."""

    def validated(self) -> SimulatedConfig:
        r = self
        if not (0 <= r.outlier_rate <= 1 and 0 <= r.doppel_rate <= 1 and r.outlier_rate + r.doppel_rate <= 1):
            raise SatsfmError("simulated backend: outlier and doppelganger rates must be in [0, 1] and sum to <= 1")
        if r.sigma_m < 0 or r.sigma_deg < 0 or not 0 <= r.topk_recall <= 1:
            raise SatsfmError("simulated backend: needs sigmas >= 0 and topk_recall in [0, 1]")
        return self


@dataclass(frozen=True)
class EnsembleConfig:
    """The ``ensemble`` backend (``satsfm.crossview.ensemble``): the ``classical`` and ``learned`` backends,
    each with its own section's settings, pooled on one scale."""

    calibration: str | None = None
    """The score calibration ``satsfm calibrate --out CAL`` wrote (``CAL/calibration.json`` or ``CAL``),
    made with the same settings of both backends; none: the one satsfm ships for its shipped learned models
    (refused beside models of the user's own)."""


@dataclass(frozen=True)
class CrossviewConfig:
    """What the cross-view stage does."""

    backend: str = "classical"
    """Which backend makes the hypotheses: ``classical`` (training-free), ``learned`` (a trained retriever and
    fine matcher: those satsfm ships, or yours from ``satsfm train``), ``ensemble`` (both, their scores
    calibrated: the shipped calibration, or ``satsfm calibrate``'s) or
    ``simulated`` (drawn from the site's truth by ``simulated``'s noise model, labelled as a simulation
    everywhere); ``gps`` (each photo's EXIF GPS fix alone, no satellite needed), or a cross-view backend
    pooled with it (``classical+gps``)."""
    top_k: int = 5
    """Hypotheses per image (the ``ensemble``: of each of its backends)."""
    cell_m: float = 70.0
    """Side of the satellite cells, true ground metres."""
    overlap: float = 0.5
    """Overlap of neighbouring cells."""
    seed: int = 0
    """Seed of the backend's random choices (the vanishing point's RANSAC; the simulation's draws)."""
    gravity: GravityConfig = field(default_factory=GravityConfig)
    """Whether each submodel's gravity is kept, judged by the pitches its images settle on
    (``satsfm.crossview.gravity``)."""
    classical: ClassicalConfig = field(default_factory=ClassicalConfig)
    simulated: SimulatedConfig = field(default_factory=SimulatedConfig)
    learned: LearnedConfig = field(default_factory=LearnedConfig)
    ensemble: EnsembleConfig = field(default_factory=EnsembleConfig)
    gps: GpsConfig = field(default_factory=GpsConfig)

    @property
    def satellite_backend(self) -> str | None:
        """The cross-view backend ``backend`` names, None for ``gps`` alone."""
        names = [n for n in self.backend.split("+") if n != GPS_BACKEND]
        return names[0] if names else None

    @property
    def with_gps(self) -> bool:
        """Whether the images' EXIF GPS fixes are hypotheses too."""
        return GPS_BACKEND in self.backend.split("+")

    def validated(self) -> CrossviewConfig:
        """Self, or a one-line error for a backend name that is not a cross-view backend, ``gps`` or one
        of them pooled with ``gps``."""
        names = self.backend.split("+")
        satellite = [n for n in names if n != GPS_BACKEND]
        if any(n not in BACKENDS for n in satellite) or len(satellite) > 1 or len(names) != len(set(names)) \
                or len(names) > 2:  # fmt: skip
            known = ", ".join((*BACKENDS, GPS_BACKEND, *(f"{b}+{GPS_BACKEND}" for b in BACKENDS)))
            raise SatsfmError(f"unknown cross-view backend {self.backend!r} (known: {known})")
        self.gps.validated()
        self.gravity.validated()
        return self

    def backend_conf(self) -> ClassicalConfig | SimulatedConfig | LearnedConfig | EnsembleConfig | None:
        """The cross-view backend's own settings (None without one)."""
        name = self.satellite_backend
        return getattr(self, name, None) if name in BACKENDS else None

    def to_dict(self) -> dict:
        return asdict(self)
