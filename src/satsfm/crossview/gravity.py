"""Whether the cross-view stage keeps a submodel's gravity, judged by the pitches its backend settles on.

Given SfM's gravity (``satsfm.sfm.submodel``), the classical matcher still searches the pitch a little
about it (``gravity_pitch_offsets_deg`` in the coarse sweep, then ``refine_pitch_offsets_deg``). About
a right gravity most of a submodel's images settle on its own pitch; about a wrong one (the model bent
or tilted as a whole, so that every image's pitch is wrong together) the right pitch lies outside the
searched range and they scatter over it. A submodel with at least ``min_images`` images, fewer than
``min_agreeing_fraction`` of which settle within ``agreement_deg`` of its pitch, hands no gravity on:
its images are matched again without it (the backend's vertical vanishing point or pitch search). Only
a backend that searches the pitch (``Backend.searches_pitch``) is judged this way: ``learned`` takes the
gravity as it is and ``simulated`` gives the truth's pitch, so their submodels keep theirs; the
``ensemble``'s pitch is that of the part whose hypothesis leads, so its views where ``learned`` leads
count as settled. Measurements: docs/experiments.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from satsfm.crossview.backends import Query
from satsfm.crossview.hypotheses import ImageHypotheses
from satsfm.errors import SatsfmError


@dataclass(frozen=True)
class GravityConfig:
    """How the cross-view stage judges a submodel's gravity (module docstring)."""

    check: bool = True
    """Judge each submodel's gravity by the pitches its images settle on, and match its images again
    without it when they do not settle on it."""
    agreement_deg: float = 0.25
    """An image settles on its SfM pitch when its backend's pitch lies within this of it (the classical
    matcher's finest pitch step) ..."""
    min_agreeing_fraction: float = 0.5
    """... and a submodel keeps its gravity when at least this fraction of its images do ..."""
    min_images: int = 3
    """... or when fewer than this many of its images have its gravity."""

    def validated(self) -> GravityConfig:
        if self.agreement_deg <= 0 or not 0 <= self.min_agreeing_fraction <= 1 or self.min_images < 1:
            raise SatsfmError("crossview gravity check: needs agreement_deg > 0, min_agreeing_fraction in [0, 1] "
                              "and min_images >= 1")  # fmt: skip
        return self


@dataclass(frozen=True)
class GravityCheck:
    """One submodel's gravity as its images' backend pitches judge it."""

    submodel: int
    stems: tuple[str, ...]
    """The images that had this submodel's gravity."""
    agreeing: int
    """How many of them settled within ``agreement_deg`` of their SfM pitch."""
    kept: bool

    def describe(self) -> str:
        verdict = "kept" if self.kept else "not kept"
        return (f"SfM gravity of submodel {self.submodel} {verdict} (the matcher's pitch agreed with it on "
                f"{self.agreeing} of {len(self.stems)} images)")  # fmt: skip

    def record(self) -> dict:
        return {"submodel": self.submodel, "images": len(self.stems), "agreeing": self.agreeing, "kept": self.kept}


def check_gravity(queries: Sequence[Query], sources: Mapping[str, int], results: Mapping[str, ImageHypotheses],
                  conf: GravityConfig) -> list[GravityCheck]:  # fmt: skip
    """Each submodel's gravity judged (module docstring): ``sources`` names, per image stem, the submodel
    its query's gravity came from; ``results`` are the backend's hypotheses of ``queries``."""
    by_submodel: dict[int, list[tuple[str, bool]]] = {}
    for query in queries:
        if query.gravity_pitch_roll_deg is None or query.stem not in sources:
            continue
        offset_deg = abs(results[query.stem].pitch_deg - query.gravity_pitch_roll_deg[0])
        settled = offset_deg <= conf.agreement_deg + 1e-6  # the pitch grid's steps, up to rounding
        by_submodel.setdefault(sources[query.stem], []).append((query.stem, settled))
    checks = []
    for submodel, images in sorted(by_submodel.items()):
        agreeing = sum(settled for _, settled in images)
        kept = len(images) < conf.min_images or agreeing >= conf.min_agreeing_fraction * len(images)
        checks.append(GravityCheck(submodel, tuple(stem for stem, _ in images), agreeing, kept))
    return checks
