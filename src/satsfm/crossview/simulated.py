"""The ``simulated`` backend: hypotheses made from the reference poses by a stated noise model.

A SIMULATION for ablations and for testing later stages without a matcher: the one backend that reads
the site's ``reference/`` (the queries carry no truth), refusing a site without it, and every output
is labelled as simulated. Per image, with one seeded generator:

- with probability ``outlier_rate`` the top-1 is a uniform outlier: east/north uniform over the
  cells' extent, heading uniform;
- else with probability ``doppel_rate`` it is a structured outlier: the true pose moved by one rigid
  transform fixed for the site (the look-alike place), so such outliers form one coherent wrong
  cluster. From ``site.json`` it maps the first doppelganger building onto its copy; without one it
  is a 180 deg turn about a point drawn once from the seed;
- else it is the true pose plus Gaussian noise (``sigma_m`` per axis, ``sigma_deg`` on heading).

When the top-1 is an outlier, the noised true pose still appears at a random lower rank with
probability ``topk_recall``. The other ranks are uniform outliers. Scores decrease with rank and carry
no information; the confidence is a constant 0.5.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyproj

from satsfm.crossview.backends import Query, SearchArea, localize_each
from satsfm.crossview.config import SimulatedConfig
from satsfm.crossview.hypotheses import ImageHypotheses
from satsfm.crossview.store import ImageStore
from satsfm.errors import SatsfmError
from satsfm.executor import Executor
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.geo.similarity import Similarity
from satsfm.io.jsonfile import read_json_object
from satsfm.io.site import load_site
from satsfm.io.wriva import WrivaExtrinsics

NAME = "simulated"


def rigid_motion(centre_from: tuple[float, float], centre_to: tuple[float, float], turn_ccw_deg: float) -> Similarity:
    """The motion taking ``centre_from`` to ``centre_to`` turned counter-clockwise by ``turn_ccw_deg``
    about it (headings turn by ``-turn_ccw_deg``)."""
    rotation = Similarity.from_yaw(1.0, -turn_ccw_deg, np.zeros(2))
    return Similarity.from_yaw(1.0, -turn_ccw_deg, np.asarray(centre_to) - rotation.apply(np.asarray(centre_from)))


def doppelganger_motion(area: SearchArea, rng: np.random.Generator) -> Similarity:
    """The site's look-alike motion (ENU to ENU), from ``site.json`` when it names doppelganger buildings."""
    record_path = area.site_root / "site.json"
    if record_path.exists():
        record = read_json_object(record_path)
        groups = record.get("doppelganger_groups") or []
        if groups:
            buildings = {b["id"]: b for b in record["layout"]["buildings"]}
            a, b = buildings[groups[0][0]], buildings[groups[0][1]]
            to_lonlat = pyproj.Transformer.from_crs(record["crs"], "EPSG:4326", always_xy=True)
            e0, n0 = record["origin_grid_m"]

            def enu(bld: dict) -> tuple[float, float]:
                lon, lat = to_lonlat.transform(e0 + bld["cx"], n0 + bld["cy"])
                x, y, _ = area.frame.enu_from_lla(lat, lon, 0.0)
                return float(x), float(y)

            return rigid_motion(enu(a), enu(b), float(b["yaw_deg"] - a["yaw_deg"]))
    e_min, e_max, n_min, n_max = area.bounds_enu_m
    pivot = (float(rng.uniform(e_min, e_max)), float(rng.uniform(n_min, n_max)))
    return rigid_motion(pivot, pivot, 180.0)


class SimulatedBackend:
    name = NAME
    simulation = True
    searches_pitch = False

    def __init__(self, top_k: int, seed: int, conf: SimulatedConfig) -> None:
        if top_k < 1:
            raise SatsfmError("simulated backend: needs top_k >= 1")
        self.top_k, self.seed, self.conf = top_k, seed, conf.validated()
        self._motion: Similarity | None = None
        self._truth: dict[str, WrivaExtrinsics] = {}

    def _reference(self, stem: str, area: SearchArea) -> WrivaExtrinsics:
        """The image's reference pose, read from the site's ``reference/``."""
        if not self._truth:
            self._truth = load_site(area.site_root).reference_extrinsics()
        ext = self._truth.get(stem)
        if ext is None:
            raise SatsfmError(f"the simulated backend needs reference metadata, and {stem} has none")
        if not ext.has_orientation:
            raise SatsfmError(f"the simulated backend needs a full reference pose, and {stem} lacks one")
        return ext

    def localize_all(self, queries: Sequence[Query], area: SearchArea, store: ImageStore | None = None,
                     executor: Executor | None = None) -> dict[str, ImageHypotheses]:  # fmt: skip
        return localize_each(self, queries, area, store, executor)

    def localize(self, query: Query, area: SearchArea) -> ImageHypotheses:
        ext = self._reference(query.stem, area)
        if self._motion is None:
            self._motion = doppelganger_motion(area, np.random.default_rng([self.seed, 1]))
        # One generator per image, keyed by the stem: results do not depend on the order images come in.
        rng = np.random.default_rng([self.seed, 2, *query.stem.encode()])
        east, north, _ = area.frame.enu_from_lla(ext.lat_deg, ext.lon_deg, 0.0)
        heading, pitch, _ = heading_pitch_roll_from_cam_from_enu(ext.cam_from_enu())
        e_min, e_max, n_min, n_max = area.bounds_enu_m

        def uniform() -> tuple[float, float, float]:
            return rng.uniform(e_min, e_max), rng.uniform(n_min, n_max), rng.uniform(-180, 180)

        def noisy(e: float, n: float, h: float) -> tuple[float, float, float]:
            return (
                e + rng.normal(0, self.conf.sigma_m),
                n + rng.normal(0, self.conf.sigma_m),
                h + rng.normal(0, self.conf.sigma_deg),
            )

        u = rng.uniform()
        truth = noisy(float(east), float(north), heading)
        if u < self.conf.outlier_rate:
            kind, poses = "uniform-outlier", [uniform()]
        elif u < self.conf.outlier_rate + self.conf.doppel_rate:
            x, y = self._motion.apply(np.array([east, north], float))
            kind, poses = "doppelganger-outlier", [noisy(float(x), float(y), float(self._motion.heading_deg(heading)))]
        else:
            kind, poses = "true", [truth]
        rest = [uniform() for _ in range(self.top_k - 1)]
        if kind != "true" and rest and rng.uniform() < self.conf.topk_recall:
            rest[int(rng.integers(len(rest)))] = truth
        poses += rest
        scores = np.sort(rng.uniform(0, 1, len(poses)))[::-1]
        hyps = tuple(area.hypothesis(e, n, h, s, NAME) for (e, n, h), s in zip(poses, scores, strict=True))
        return ImageHypotheses(query.stem, hyps, pitch_deg=pitch, status=f"simulated {kind}", confidence=0.5)
