"""Benchmark the classical cross-view backend: seconds per 640x480 image against a 420 m x 420 m search
area at 0.5 m, and its accuracy on the same synthetic campus images.

Run by hand (not a test):

    OMP_NUM_THREADS=1 python benchmarks/crossview_bench.py [--images 6] [--gravity] [--out bench.json]

Without ``--gravity`` the matcher has no SfM: pitch and roll from the vertical vanishing point, or its
candidate pitches where none is found; with it, each image gets its true pitch and roll, as an SfM
submodel's gravity gives them. The target is <= 2 s per image per core.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from satsfm.crossview.backends import Query, make_backend
from satsfm.crossview.pipeline import CrossviewConfig, search_area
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
    parser.add_argument("--out", type=Path, help="write the figures as JSON here too")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        site_dir = synthesize_site(SynthConfig(scenario="campus", n_images=args.images, half_extent_m=210.0),
                                   Path(tmp) / "synth-campus-420m")  # fmt: skip
        site = load_site(site_dir)
        area = search_area(site, CrossviewConfig())
        backend = make_backend("classical")
        t0 = time.perf_counter()
        backend.localize(Query("warm", site.image_paths[0], None), area)  # builds the satellite spectra once
        setup_s = time.perf_counter() - t0
        times, errors_m, errors_deg = [], [], []
        for path in site.image_paths:
            meta = read_metadata(site.reference_paths[path.stem])
            heading, pitch, roll = heading_pitch_roll_from_cam_from_enu(meta.extrinsics.cam_from_enu())
            gravity = (pitch, roll) if args.gravity else None
            t0 = time.perf_counter()
            result = backend.localize(Query(path.stem, path, meta.intrinsics, gravity_pitch_roll_deg=gravity), area)
            times.append(time.perf_counter() - t0)
            east, north, _ = area.frame.enu_from_lla(meta.extrinsics.lat_deg, meta.extrinsics.lon_deg, 0.0)
            top = result.hypotheses[0]
            errors_m.append(float(np.hypot(top.east_m - east, top.north_m - north)))
            errors_deg.append(abs(float(angle_diff_deg(top.heading_deg, heading))))
    figures = {
        "search_area_m": 420,
        "gravity": args.gravity,
        "cells": len(area.cells),
        "setup_s": setup_s,
        "seconds_per_image_median": float(np.median(times)),
        "seconds_per_image_max": float(np.max(times)),
        "top1_error_m_median": float(np.median(errors_m)),
        "top1_heading_error_deg_median": float(np.median(errors_deg)),
        "within_5m": float(np.mean(np.array(errors_m) < 5.0)),
    }
    print(json.dumps(figures, indent=2))
    if args.out:
        args.out.write_text(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
