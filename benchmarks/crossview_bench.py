"""Benchmark the classical cross-view backend: seconds per 640x480 image against a 420 m x 420 m search
area at 0.5 m, and its accuracy on the same synthetic campus images.

Run by hand (not a test):

    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/crossview_bench.py [--images 6] [--gravity]
        [--no-ground-map] [--out bench.json]

(``taskset`` keeps OpenCV's threads on the one core too.)

Without ``--gravity`` the matcher has no SfM: pitch and roll from the vertical vanishing point, or its
candidate pitches where none is found; with it, each image gets its true pitch and roll, as an SfM
submodel's gravity gives them. The images go through ``localize_all`` as the stage runs them: views with
little ground in sight wait for the ground map the others teach and are matched with it
(``--no-ground-map``: every image on its ground alone); their seconds are reported apart. The target is
<= 2 s per image per core.
"""

from __future__ import annotations

import argparse
import itertools
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from satsfm.crossview.backends import Query, make_backend
from satsfm.crossview.classical import ClassicalConfig
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.pipeline import search_area
from satsfm.crossview.store import ImageStore
from satsfm.geo.angles import angle_diff_deg
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.io.site import load_site
from satsfm.io.wriva import read_metadata
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.generate import synthesize_site


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=6)
    parser.add_argument("--gravity", action="store_true", help="pitch and roll from the reference, as from SfM")
    parser.add_argument("--no-ground-map", action="store_true", help="match every image on its ground alone")
    parser.add_argument("--out", type=Path, help="write the figures as JSON here too")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        site_dir = synthesize_site(SynthConfig(scenario="campus", n_images=args.images, half_extent_m=210.0),
                                   Path(tmp) / "synth-campus-420m")  # fmt: skip
        site = load_site(site_dir)
        area = search_area(site, CrossviewConfig())
        backend = make_backend(CrossviewConfig(classical=ClassicalConfig(ground_map=not args.no_ground_map)))
        t0 = time.perf_counter()
        backend.localize(Query("warm", site.image_paths[0], None), area)  # builds the satellite spectra once
        setup_s = time.perf_counter() - t0
        queries, truth = [], {}
        for path in site.image_paths:
            meta = read_metadata(site.reference_paths[path.stem])
            heading, pitch, roll = heading_pitch_roll_from_cam_from_enu(meta.extrinsics.cam_from_enu())
            gravity = (pitch, roll) if args.gravity else None
            queries.append(Query(path.stem, path, meta.intrinsics, gravity_pitch_roll_deg=gravity))
            east, north, _ = area.frame.enu_from_lla(meta.extrinsics.lat_deg, meta.extrinsics.lon_deg, 0.0)
            truth[path.stem] = (east, north, heading)
        stamps = [("", time.perf_counter(), time.process_time())]
        store = ImageStore(progress=lambda stem: stamps.append((stem, time.perf_counter(), time.process_time())))
        results = backend.localize_all(queries, area, store)
        seconds = {stem: t - t_before for (_, t_before, _), (stem, t, _) in itertools.pairwise(stamps)}
        cpu_seconds = {stem: c - c_before for (_, _, c_before), (stem, _, c) in itertools.pairwise(stamps)}
        waited = {stem for stem, r in results.items() if "m2 of ground in view" in r.status}
        errors_m, errors_deg = [], []
        for stem, result in results.items():
            east, north, heading = truth[stem]
            top = result.hypotheses[0]
            errors_m.append(float(np.hypot(top.east_m - east, top.north_m - north)))
            errors_deg.append(abs(float(angle_diff_deg(top.heading_deg, heading))))
    waiting_s = [seconds[stem] for stem in waited]
    alone_s = [seconds[stem] for stem in results if stem not in waited]
    cpu_alone_s = [cpu_seconds[stem] for stem in results if stem not in waited]
    cpu_waiting_s = [cpu_seconds[stem] for stem in waited]
    figures = {
        "search_area_m": 420,
        "gravity": args.gravity,
        "cells": len(area.cells),
        "setup_s": setup_s,
        "seconds_per_image_mean": float(np.mean(list(seconds.values()))),
        "seconds_per_image_median": float(np.median(alone_s)) if alone_s else None,
        "seconds_per_image_max": float(np.max(alone_s)) if alone_s else None,
        "images_waiting_for_the_ground_map": len(waiting_s),
        "seconds_waiting_images_median": float(np.median(waiting_s)) if waiting_s else None,
        # CPU time of this process: what the machine's other load does not stretch (OpenCV's own threads add to it)
        "cpu_seconds_per_image_mean": float(np.mean(list(cpu_seconds.values()))),
        "cpu_seconds_per_image_median": float(np.median(cpu_alone_s)) if cpu_alone_s else None,
        "cpu_seconds_waiting_images_median": float(np.median(cpu_waiting_s)) if cpu_waiting_s else None,
        "top1_error_m_median": float(np.median(errors_m)),
        "top1_heading_error_deg_median": float(np.median(errors_deg)),
        "within_5m": float(np.mean(np.array(errors_m) < 5.0)),
    }
    print(json.dumps(figures, indent=2))
    if args.out:
        args.out.write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
