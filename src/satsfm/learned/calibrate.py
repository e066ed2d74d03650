"""``satsfm calibrate``: the ``ensemble``'s score calibration, fitted on posed sites (their ``reference/``
the labels, as in training; never a held-out synthetic site).

Each part of the ensemble (``crossview.config.ENSEMBLE_PARTS``) runs the cross-view stage on every site
with the settings given (``OUT/sites/<site>/<part>/crossview/``: a rerun reuses the finished sites and
images); each of its hypotheses is labelled right when it lies within ``WITHIN_M`` of the camera's
reference position, and the part's scores are mapped to the share of right ones
(``satsfm.crossview.calibration``). Writes ``OUT/config.toml`` (the settings), ``OUT/calibration.json``
(the maps, the parts' settings, the sites) and ``OUT/labels.csv`` (part, site, image, rank, score,
distance to the camera in metres). Use sites the models were not trained on: a model's scores on its
own training images are higher than on a new site's, and the calibration would trust them too much.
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
from satsfm.crossview.calibration import WITHIN_M, Calibration, fit_score_map, write_calibration
from satsfm.crossview.config import ENSEMBLE_PARTS, CrossviewConfig, EnsembleConfig
from satsfm.crossview.hypotheses import FALLBACK_BACKEND
from satsfm.crossview.pipeline import default_executor
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.crossview.tiling import site_frame
from satsfm.errors import SatsfmError
from satsfm.geo.raster import GeoRaster
from satsfm.learned.samples import posed_images, posed_site
from satsfm.settings import to_toml

log = logging.getLogger(__name__)

LABEL_COLUMNS = ("part", "site", "image", "rank", "score", "distance_m")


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
    rows: list[tuple[str, str, str, int, float, float]] = []
    names = []
    for site_dir in sites:
        site = posed_site(site_dir)
        names.append(site.name)
        frame = site_frame([GeoRaster(path) for path in site.raster_paths])  # the frame of both parts' hypotheses
        truth = {p.stem: (p.east_m, p.north_m) for p in posed_images(site, frame)}
        for part, part_conf in parts.items():
            hyps = crossview_run(site.root, out / "sites" / site.name / part, part_conf, executor=executors[part])
            for stem, image in sorted(hyps.images.items()):
                if stem not in truth:
                    continue
                for rank, h in enumerate(x for x in image.hypotheses if x.backend != FALLBACK_BACKEND):
                    rows.append((part, site.name, stem, rank, h.score, math.dist(truth[stem], (h.east_m, h.north_m))))
        log.info("calibrate: %s: %d labelled hypotheses so far", site.name, len(rows))
    maps = {}
    for part in ENSEMBLE_PARTS:
        scores = np.array([r[4] for r in rows if r[0] == part])
        right = np.array([r[5] <= WITHIN_M for r in rows if r[0] == part])
        maps[part] = fit_score_map(scores, right)
        log.info("calibrate: %s: %d hypotheses, %d within %.0f m, %d knots, P %.3f .. %.3f", part,
                 maps[part].hypotheses, maps[part].right, WITHIN_M, len(maps[part].scores),
                 maps[part].probabilities[0], maps[part].probabilities[-1])  # fmt: skip
    with (out / "labels.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(LABEL_COLUMNS)
        writer.writerows(rows)
    calibration = Calibration(maps, {part: part_settings(conf, part) for part in ENSEMBLE_PARTS}, tuple(names))
    return write_calibration(out / "calibration.json", calibration)
