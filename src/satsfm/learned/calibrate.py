"""``satsfm calibrate``: the ``ensemble``'s score calibration, fitted on posed sites (their ``reference/``
the labels, as in training; never a held-out synthetic site).

Each part of the ensemble (``crossview.config.ENSEMBLE_PARTS``) runs the cross-view stage on every site
with the settings given twice, as a run has it match its images: each image by itself
(``OUT/sites/<site>/<part>/crossview/``), and after the site's SfM (``OUT/sites/<site>/sfm/``, the default
``SfmConfig``, as ``satsfm run``'s first pass) with each registered image's submodel gravity and ground
(``OUT/sites/<site>/<part>/with-sfm/crossview/``); a rerun reuses the finished stages and images. Each
hypothesis is labelled right when it lies within ``WITHIN_M`` of the camera's reference position, and each
part's scores in each condition (``calibration.CONDITIONS``: the second run's images that kept their SfM
gravity are the ``sfm-gravity`` ones) are mapped to the share of right ones, and the right ones' distances
to a spread (``satsfm.crossview.calibration``). Writes ``OUT/config.toml`` (the settings),
``OUT/calibration.json`` (the maps, the parts' settings, the sites) and ``OUT/labels.csv`` (condition, part,
site, image, rank, score, distance to the camera in metres). Use sites the models were not trained on: a
model's scores on its own training images are higher than on a new site's, and the calibration would trust
them too much.
"""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from satsfm.crossview.backends import part_settings
from satsfm.crossview.calibration import (
    CONDITIONS,
    OWN_GRAVITY,
    SFM_GRAVITY,
    WITHIN_M,
    Calibration,
    fit_score_map,
    right_spread_m,
    write_calibration,
)
from satsfm.crossview.config import ENSEMBLE_PARTS, CrossviewConfig, EnsembleConfig
from satsfm.crossview.hypotheses import FALLBACK_BACKEND
from satsfm.crossview.pipeline import default_executor, images_with_sfm_gravity
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.crossview.tiling import site_frame
from satsfm.errors import SatsfmError
from satsfm.geo.raster import GeoRaster
from satsfm.learned.samples import posed_images, posed_site
from satsfm.settings import to_toml
from satsfm.sfm import SfmConfig
from satsfm.sfm import run as sfm_run

log = logging.getLogger(__name__)

LABEL_COLUMNS = ("condition", "part", "site", "image", "rank", "score", "distance_m")


def calibrate(sites: Sequence[str | Path], out: str | Path, conf: CrossviewConfig | None = None,
              workers: int = 1) -> Path:  # fmt: skip
    """Fit the score calibration of the ensemble's parts, run with ``conf``'s settings, on posed ``sites``;
    the path of ``OUT/calibration.json``. ``workers``: the processes a part's images run in where it gains
    from them (``crossview.pipeline.default_executor``; 0: one per CPU)."""
    conf = replace(conf or CrossviewConfig(), ensemble=EnsembleConfig())
    if not sites:
        raise SatsfmError("satsfm calibrate needs one or more posed sites")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # the settings of the ensemble it calibrates (each part runs with them)
    ensemble_conf = replace(conf, backend="ensemble")
    (out / "config.toml").write_text(f"# satsfm calibrate {' '.join(map(str, sites))}\n" + to_toml(ensemble_conf))
    parts = {part: replace(conf, backend=part) for part in ENSEMBLE_PARTS}
    executors = {part: default_executor(part_conf, workers) for part, part_conf in parts.items()}
    rows: list[tuple[str, str, str, str, int, float, float]] = []
    names = []
    for site_dir in sites:
        site = posed_site(site_dir)
        names.append(site.name)
        frame = site_frame([GeoRaster(path) for path in site.raster_paths])  # the frame of both parts' hypotheses
        truth = {p.stem: (p.east_m, p.north_m) for p in posed_images(site, frame)}
        site_out = out / "sites" / site.name
        submodels = sfm_run(site.root, site_out, SfmConfig()).submodels
        for part, part_conf in parts.items():
            alone = crossview_run(site.root, site_out / part, part_conf, executor=executors[part])
            sfm_out = site_out / part / "with-sfm"
            with_sfm = crossview_run(site.root, sfm_out, part_conf, submodels=submodels, executor=executors[part])
            matched = {OWN_GRAVITY: (alone, set(alone.images)),
                       SFM_GRAVITY: (with_sfm, images_with_sfm_gravity(submodels, sfm_out))}  # fmt: skip
            for condition, (hyps, stems) in matched.items():
                for stem in sorted(stems & set(truth) & set(hyps.images)):
                    kept = (x for x in hyps.images[stem].hypotheses if x.backend != FALLBACK_BACKEND)
                    for rank, h in enumerate(kept):
                        distance_m = math.dist(truth[stem], (h.east_m, h.north_m))
                        rows.append((condition, part, site.name, stem, rank, h.score, distance_m))
        log.info("calibrate: %s: %d labelled hypotheses so far", site.name, len(rows))
    maps: dict[str, dict] = {condition: {} for condition in CONDITIONS}
    for condition in CONDITIONS:
        for part in ENSEMBLE_PARTS:
            labelled = [r for r in rows if r[0] == condition and r[1] == part]
            if not labelled:
                why = " (SfM registered none of their images)" if condition == SFM_GRAVITY else ""
                raise SatsfmError(f"satsfm calibrate: no {condition} hypothesis of the {part} backend here{why}")
            scores, distances_m = np.array([r[5] for r in labelled]), np.array([r[6] for r in labelled])
            score_map = fit_score_map(scores, distances_m <= WITHIN_M, right_spread_m(distances_m))
            maps[condition][part] = score_map
            log.info("calibrate: %s, %s: %d hypotheses, %d within %.0f m (spread %.2f m), %d knots, P %.3f .. %.3f",
                     part, condition, score_map.hypotheses, score_map.right, WITHIN_M, score_map.spread_m,
                     len(score_map.scores), score_map.probabilities[0], score_map.probabilities[-1])  # fmt: skip
    with (out / "labels.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(LABEL_COLUMNS)
        writer.writerows(rows)
    calibration = Calibration(maps, {part: part_settings(conf, part) for part in ENSEMBLE_PARTS}, tuple(names))
    return write_calibration(out / "calibration.json", calibration)
