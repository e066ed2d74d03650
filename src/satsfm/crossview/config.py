"""Settings of the cross-view stage: the tiling, how many hypotheses, which backend, and each backend's."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from satsfm.crossview.classical.config import ClassicalConfig
from satsfm.errors import SatsfmError
from satsfm.learned.config import LearnedConfig

BACKENDS = ("classical", "learned", "simulated")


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
class CrossviewConfig:
    """What the cross-view stage does."""

    backend: str = "classical"
    """Which backend makes the hypotheses: ``classical`` (training-free), ``learned`` (a trained retriever,
    ``satsfm train retrieval``) or ``simulated`` (drawn from the site's truth by ``simulated``'s noise model,
    labelled as a simulation everywhere)."""
    top_k: int = 5
    """Hypotheses per image."""
    cell_m: float = 70.0
    """Side of the satellite cells, true ground metres."""
    overlap: float = 0.5
    """Overlap of neighbouring cells."""
    seed: int = 0
    """Seed of the backend's random choices (the vanishing point's RANSAC; the simulation's draws)."""
    classical: ClassicalConfig = field(default_factory=ClassicalConfig)
    simulated: SimulatedConfig = field(default_factory=SimulatedConfig)
    learned: LearnedConfig = field(default_factory=LearnedConfig)

    def backend_conf(self) -> ClassicalConfig | SimulatedConfig | LearnedConfig | None:
        """The chosen backend's own settings (None for a backend without them)."""
        return getattr(self, self.backend, None) if self.backend in BACKENDS else None

    def to_dict(self) -> dict:
        return asdict(self)
