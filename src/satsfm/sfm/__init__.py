"""SfM submodels from an unordered ground collection (pycolmap): pair selection, doppelganger pruning,
SIFT matching with strict verification, incremental mapping, levelled submodel summaries."""

from satsfm.sfm.config import SfmConfig
from satsfm.sfm.pipeline import SfmResult, run

__all__ = ["SfmConfig", "SfmResult", "run"]
