"""The settings of ``satsfm run``, ``satsfm demo`` and ``satsfm batch``: each stage's config, nested, and the
few of their own."""

from __future__ import annotations

from dataclasses import dataclass, field

from satsfm.alignment.split import AlignConfig
from satsfm.crossview.config import CrossviewConfig
from satsfm.errors import SatsfmError
from satsfm.sfm.config import SfmConfig


@dataclass(frozen=True)
class RunConfig:
    """Every stage of ``satsfm run``."""

    crossview: CrossviewConfig = field(default_factory=CrossviewConfig)
    """The cross-view stage (``satsfm crossview``)."""
    sfm: SfmConfig = field(default_factory=SfmConfig)
    """The SfM stage (``satsfm sfm``)."""
    align: AlignConfig = field(default_factory=AlignConfig)
    """Consensus and alignment (``satsfm align``)."""
    resolve_doppelgangers: bool = True
    """SfM and cross-view twice: the first pass's top-1s prune SfM's doppelganger edges (module docstring)."""
    priors_for_sfm: bool = False
    """Cross-view first, without SfM gravity, its top-1s SfM's priors for spatial pairs and pruning."""
    measured_heights: bool = True
    """After the two passes, the kept one's cross-view stage again with each reliably placed camera's height
    as its aligned model measures it, aligned again, and kept where its placements are backed at least as
    well (``satsfm.run``); with a backend that takes the height (``crossview.backends.runs_classical``)."""
    calibration: str | None = None
    """A calibration file (``satsfm.camera.calibration``): those cameras are used as given; the others come
    from EXIF and SfM's self-calibration."""
    workers: int = 0
    """Processes of this machine the cross-view stage's images run in (``satsfm.executor.worker_pool``,
    for a backend that gains from them: ``crossview.backends.runs_classical``): 0 one per CPU this
    process may use (as many as the available memory holds), 1 this process alone. The hypotheses are the
    same for any number."""


@dataclass(frozen=True)
class DemoConfig:
    """The demo: a synthetic campus walked half round, and everything run on it."""

    images: int = 40
    """Ground images."""
    half_extent_m: float = 150.0
    """The site's half size."""
    seed: int = 0
    """The site's seed (a tuning seed: the demo never uses a held-out one)."""
    run: RunConfig = field(default_factory=RunConfig)
    """``satsfm run``'s settings."""


EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class BatchConfig:
    """Many sites (``satsfm.batch``)."""

    executor: str = "local"
    """Where the work runs: ``local`` (this process, one site and image after another) or ``ray`` (each
    site a Ray task, and each image of its cross-view passes; ``satsfm[ray]``)."""
    ray_address: str | None = None
    """An existing Ray cluster's address (``ray`` executor); none: a local cluster of ``workers`` CPUs,
    started for the batch and stopped after it."""
    workers: int = 2
    """CPUs of the local Ray cluster."""
    run: RunConfig = field(default_factory=RunConfig)
    """``satsfm run``'s settings, for every site."""

    def validated(self) -> BatchConfig:
        if self.executor not in EXECUTORS:
            raise SatsfmError(f"unknown executor {self.executor!r} (known: {', '.join(EXECUTORS)})")
        if self.workers < 1:
            raise SatsfmError(f"workers must be at least 1, got {self.workers}")
        return self
