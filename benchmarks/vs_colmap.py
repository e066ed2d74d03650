"""``satsfm run`` against plain COLMAP on the same photos: each stage's wall time and what each gives, on
synthetic ``campus`` sites (a tuning seed), the two run one after the other in one benchmark run.

Plain COLMAP is what a user runs today: pycolmap's SIFT (one camera per image, from its EXIF),
exhaustive matching, incremental mapping, ``--threads`` threads throughout. It has no geo-registration: its
largest model is fitted to the truth by a similarity, for reference only (the best any alignment of it
could do). ``satsfm run`` works on the site's blind copy (images and rasters, no ``reference/``) with its
defaults and ``--threads`` for SfM's extraction and matching, and is scored against the truth afterwards;
its peak memory is that of its own process (not of the worker processes its cross-view stage's
images run in).

Run by hand (not a test), on a machine otherwise idle:

    python benchmarks/vs_colmap.py [--images 60 300] [--seed 0] [--threads 2]
                                   [--results benchmarks/results/vs_colmap.md]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pycolmap
from heldout import blind_copy

from satsfm.evaluation.summaries import evaluate
from satsfm.geo.enu import LocalEnu
from satsfm.geo.similarity import fit_similarity
from satsfm.io.site import load_site
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.generate import synthesize_site


def plain_colmap(site: Path, work: Path, threads: int) -> dict:
    """Extraction, exhaustive matching and incremental mapping of the site's images: seconds per step, the
    images in the largest model, and once it is fitted to the truth, the P90 of its images' horizontal
    errors (m) and the share of all images within 5 m."""
    images = load_site(site).image_dir
    database = work / "database.db"
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = threads
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = threads
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.num_threads = mapping.mapper.num_threads = threads
    seconds = {}
    t0 = time.perf_counter()
    pycolmap.extract_features(database, images, camera_mode=pycolmap.CameraMode.PER_IMAGE,
                              extraction_options=extraction, device=pycolmap.Device.cpu)  # fmt: skip
    seconds["extract_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pycolmap.match_exhaustive(database, matching_options=matching, device=pycolmap.Device.cpu)
    seconds["match_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    (work / "sparse").mkdir()
    models = pycolmap.incremental_mapping(database, images, work / "sparse", options=mapping)
    seconds["map_s"] = time.perf_counter() - t0
    largest = max(models.values(), key=lambda rec: rec.num_reg_images(), default=None)
    truth = load_site(site).reference_extrinsics()
    frame = LocalEnu.from_mean([e.lat_deg for e in truth.values()], [e.lon_deg for e in truth.values()])
    errors: list[float] = []
    registered = 0
    if largest is not None:
        stems = {Path(im.name).stem: im for im in largest.images.values() if im.has_pose}
        registered = len(stems)
        common = [s for s in stems if s in truth]
        if len(common) >= 3:
            model_xyz = np.array([stems[s].projection_center() for s in common])
            enu_xyz = np.array([frame.enu_from_lla(truth[s].lat_deg, truth[s].lon_deg, truth[s].alt_m or 0.0)
                                for s in common])  # fmt: skip
            enu_from_model = fit_similarity(model_xyz, enu_xyz)
            fitted = np.array([enu_from_model.apply(p) for p in model_xyz])
            errors = list(np.hypot(*(fitted - enu_xyz)[:, :2].T))
    return {**seconds, "wall_s": sum(seconds.values()), "images": len(truth), "registered": registered,
            "p90_m": float(np.percentile(errors, 90)) if errors else None,
            "within_5m": sum(e <= 5.0 for e in errors) / len(truth)}  # fmt: skip


def satsfm_run(truth: Path, work: Path, threads: int) -> dict:
    """``satsfm run`` on the blind copy in a process of its own: its stage timings, peak memory and scores."""
    blind = blind_copy(truth, work / "blind" / truth.name)
    out = work / "run"
    code = (f"import json, resource; from satsfm.run import run; from satsfm.config import RunConfig; "
            f"from satsfm.settings import from_mapping; "
            f"conf = from_mapping(RunConfig, {{'sfm': {{'num_threads': {threads}}}}}, ''); "
            f"summary = run({str(blind)!r}, {str(out)!r}, conf); "
            f"peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; "
            f"print(json.dumps([summary['timings_s'], peak]))")  # fmt: skip
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    wall_s = time.perf_counter() - t0
    timings, peak_kib = json.loads(done.stdout.strip().splitlines()[-1])
    ev = evaluate(out, truth)
    return {"stages_s": timings, "wall_s": wall_s, "peak_mib": peak_kib / 1024,
            "images": ev["images"]["input"], "registered": ev["images"]["sfm_registered"],
            "p90_m": ev["p90_error_m"], "within_5m": ev["fraction_within_5m"]}  # fmt: skip


def _commit() -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--images", type=int, nargs="+", default=[60, 300])
    parser.add_argument("--seed", type=int, default=0, help="the sites' seed (a tuning seed)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--results", type=Path)
    args = parser.parse_args()
    lines = [f"`satsfm run` against plain COLMAP (pycolmap {pycolmap.__version__}), {args.threads} threads, "
             f"{os.cpu_count()} CPUs ({platform.processor() or platform.machine()}); commit {_commit()}, "
             f"{time.strftime('%Y-%m-%d')}. Command: `python benchmarks/vs_colmap.py --images "
             f"{' '.join(map(str, args.images))}`.", ""]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.images:
            work = Path(tmp) / f"campus-{n}"
            truth = synthesize_site(SynthConfig(scenario="campus", n_images=n, seed=args.seed), work / "truth" / "site")
            (work / "colmap").mkdir()
            colmap = plain_colmap(truth, work / "colmap", args.threads)
            print(json.dumps({"images": n, "colmap": colmap}), flush=True)
            ours = satsfm_run(truth, work / "satsfm", args.threads)
            print(json.dumps({"images": n, "satsfm": ours}), flush=True)
            stages = ", ".join(f"{k.removesuffix('_s').replace('_', ' ')} {v:.0f}" for k, v in ours["stages_s"].items())
            lines += [
                f"Campus of {n} views (seed {args.seed}):",
                "",
                "| | seconds | stages, s | registered | P90 m | within 5 m | peak MiB |",
                "|---|---|---|---|---|---|---|",
                f"| plain COLMAP, its largest model fitted to the truth (P90 of its images) | {colmap['wall_s']:.0f} | "
                f"extract {colmap['extract_s']:.0f}, match {colmap['match_s']:.0f}, map {colmap['map_s']:.0f} | "
                f"{colmap['registered']} / {colmap['images']} | {_fmt(colmap['p90_m'])} | "
                f"{100 * colmap['within_5m']:.0f}% | - |",
                f"| `satsfm run`, truth-free (P90 of every image) | {ours['wall_s']:.0f} | {stages} | "
                f"{ours['registered']} / {ours['images']} | {_fmt(ours['p90_m'])} | {100 * ours['within_5m']:.0f}% | "
                f"{ours['peak_mib']:.0f} |",
                "",
                f"Ratio of wall times, satsfm / COLMAP: {ours['wall_s'] / colmap['wall_s']:.2f}x (target <= 1.0x).",
                "",
            ]  # fmt: skip
    text = "\n".join(lines)
    print(text)
    if args.results:
        args.results.write_text(text)


if __name__ == "__main__":
    main()
