"""The scenario suite on held-out seeds, truth-free: campus, two-zones, degraded 0-4 and sparse, each with
the generator's default several-device collection, synthesized, copied without its truth (``reference/``
and ``site.json``), run end to end on the copy, then scored against the truth; one table of accuracy
and time per scenario, ours against the top-1 baseline, written to ``benchmarks/results/heldout.md`` with
the commit it measured.

Run by hand (not a test), on held-out seeds (``satsfm.synthetic.config.HELDOUT_SEEDS``, which nothing
else may use) or, for tuning, on others:

    python benchmarks/heldout.py [--seed 9001] [--backend classical ...] [--exif-strip 0.3] [--gps 0.5]
                                 [--only campus] [--keep DIR] [--results benchmarks/results/heldout.md [--append]]

Several backends run on the same sites, one row each; ``--gps F`` writes a phone GPS fix into the EXIF
of a fraction F of the images (the generator's ``gps_*`` knobs: 8 m per axis, 20% outliers 50-500 m
away), for the ``gps`` backends:

    python benchmarks/heldout.py --only campus --gps 0.5 --backend classical gps classical+gps

With ``--retrieval RUN`` it measures the cross-view stage alone instead (no SfM: EXIF cameras, vanishing
points), the learned retriever trained in ``RUN`` beside the classical matcher on the same blind sites:
recall@1 and @5 of a cell holding the camera, the share whose best right hypothesis' heading is within
22.5 deg (``satsfm.evaluation.retrieval``), the share whose top-1 lies within 5 m, and seconds per image:

    python benchmarks/heldout.py --retrieval RUN --only campus degraded-4 --results benchmarks/results/retrieval.md

With ``--retrieval RUN --fine FINE`` the learned backend refines each retrieved placement with the fine
matcher trained in ``FINE``; with ``--score-calibration CAL`` (``satsfm calibrate``) a third row is the
``ensemble`` of both. Each gives the top-1 within 5 m too. With ``--right-cell`` too it measures the fine
stage given the right cell (the 70 m cell of the site's tiling whose centre is nearest the camera, its
bounding box in ENU): the retriever's best placement and coarse heading there refined as the learned
backend refines it; the median position and heading error of the refined pose and of the retriever's
placement, and the share within 1, 2 and 5 m:

    python benchmarks/heldout.py --retrieval RUN --fine FINE --right-cell --only campus degraded-4

The suite's ``learned`` and ``ensemble`` rows take their models from ``--weights RUN --fine-weights FINE``
and the ensemble's calibration from ``--score-calibration CAL``:

    python benchmarks/heldout.py --backend ensemble --weights RUN --fine-weights FINE --score-calibration CAL
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from satsfm.crossview.config import CrossviewConfig, EnsembleConfig
from satsfm.crossview.pipeline import image_queries, search_area
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.evaluation.retrieval import score_retrieval
from satsfm.evaluation.summaries import evaluate
from satsfm.geo.angles import angle_diff_deg
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.io.site import load_site
from satsfm.learned.backend import LearnedBackend, feature_enu_m, placements, query_view
from satsfm.learned.config import LearnedConfig
from satsfm.run import RunConfig, run
from satsfm.synthetic.config import HELDOUT_SEEDS, SynthConfig
from satsfm.synthetic.generate import synthesize_site

SCENARIOS = [("campus", 0), ("two-zones", 0), *(("degraded", step) for step in range(5)), ("sparse", 0)]
COLUMNS = {
    "scenario": "scenario", "backend": "backend", "images": "images", "sfm_registered": "SfM registered",
    "submodels": "submodels",
    "top1_within_5m": "top-1 within 5 m", "final_within_5m": "final within 5 m", "p90_m": "P90 m",
    "baseline_p90_m": "baseline P90 m", "faildet_median_m": "+Fail.Det. median m",
    "faildet_median_deg": "+Fail.Det. median deg", "faildet_images": "+Fail.Det. images",
    "scale_aligned": "scale", "wall_s": "time s",
}  # fmt: skip
RETRIEVAL_COLUMNS = {
    "scenario": "scenario", "backend": "backend", "images": "images", "recall_at_1": "recall@1",
    "recall_at_5": "recall@5", "heading_within": "best right cell's heading within 22.5 deg",
    "top1_within_5m": "top-1 within 5 m", "s_per_image": "s / image",
}  # fmt: skip
FINE_COLUMNS = {
    "scenario": "scenario", "images": "images", "median_m": "median m", "median_deg": "median deg",
    "within_1m": "within 1 m", "within_2m": "within 2 m", "within_5m": "within 5 m",
    "coarse_median_m": "retriever's placement median m", "coarse_median_deg": "retriever's median deg",
    "s_per_image": "s / image",
}  # fmt: skip


def blind_copy(site: Path, out: Path) -> Path:
    """The site as a real test site ships it: its images and rasters, no ``reference/``, no ``site.json``."""
    out.mkdir(parents=True)
    for folder in ("ground", "maxar"):
        shutil.copytree(site / folder, out / folder)
    return out


def scenario_sites(scenario: str, step: int, seed: int, work: Path, exif_strip: float,
                   gps: float = 0.0) -> tuple[str, Path, Path]:  # fmt: skip
    """A scenario's name, its synthesized site (the truth) and that site's blind copy, under ``work/<name>/``."""
    name = scenario if scenario != "degraded" else f"degraded-{step}"
    conf = SynthConfig(scenario=scenario, degraded_step=step, seed=seed, exif_strip_fraction=exif_strip,
                       gps_fraction=gps)  # fmt: skip
    truth = synthesize_site(conf, work / name / "truth" / name, heldout=seed in HELDOUT_SEEDS)
    return name, truth, blind_copy(truth, work / name / "blind" / name)


def run_scenario(name: str, truth: Path, blind: Path, work: Path, backend: str, models: CrossviewConfig) -> dict:
    """``satsfm run`` of one backend (the trained models and calibration ``models`` names) on a blind site,
    scored against its truth."""
    out = work / name / f"run-{backend}"
    t0 = time.perf_counter()
    run(blind, out, RunConfig(crossview=dataclasses.replace(models, backend=backend)))
    wall_s = time.perf_counter() - t0
    ev = evaluate(out, truth)
    return {
        "scenario": name, "backend": backend, "images": ev["images"]["input"],
        "sfm_registered": ev["images"]["sfm_registered"],
        "submodels": ev["submodels"]["sfm"], "top1_within_5m": ev["fraction_within_5m_ours"],
        "final_within_5m": ev["fraction_within_5m"], "p90_m": ev["p90_error_m"],
        "baseline_p90_m": ev["baseline"]["p90_error_m"], "faildet_median_m": ev["median_error_m"]["faildet"],
        "faildet_median_deg": ev["median_heading_error_deg"]["faildet"], "faildet_images": ev["images"]["faildet"],
        "scale_aligned": ev["scale"]["aligned"], "wall_s": round(wall_s, 1),
    }  # fmt: skip


def true_poses(truth: Path, area) -> dict[str, tuple[float, float, float]]:
    """Each reference image's east, north (m, the area's ENU) and heading (deg): scoring only."""
    poses = {}
    for stem, ext in load_site(truth).reference_extrinsics().items():
        east, north, _ = area.frame.enu_from_lla(ext.lat_deg, ext.lon_deg, 0.0)
        poses[stem] = (float(east), float(north), heading_pitch_roll_from_cam_from_enu(ext.cam_from_enu())[0])
    return poses


def retrieval_scenario(scenario: str, step: int, seed: int, work: Path, weights: Path, exif_strip: float,
                       fine: Path | None = None, calibration: Path | None = None) -> list[dict]:  # fmt: skip
    """The learned (with ``fine``, refined) and the classical cross-view stage on one blind site, and with
    ``calibration`` the ensemble of both, scored as retrieval and by the top-1 within 5 m."""
    name, truth, blind = scenario_sites(scenario, step, seed, work, exif_strip)
    learned = LearnedConfig(weights=str(weights), fine_weights=None if fine is None else str(fine))
    ensemble = EnsembleConfig(calibration=None if calibration is None else str(calibration))
    rows = []
    for backend in ("learned", "classical", *(("ensemble",) if calibration else ())):
        cv_conf = CrossviewConfig(backend=backend, learned=learned, ensemble=ensemble)
        t0 = time.perf_counter()
        hyps = crossview_run(blind, work / name / f"crossview-{backend}", cv_conf)
        wall_s = time.perf_counter() - t0
        score = score_retrieval(hyps, truth, cv_conf)
        poses = true_poses(truth, search_area(load_site(blind, require_rasters=True), cv_conf))
        top1 = [math.dist(poses[stem][:2], (image.hypotheses[0].east_m, image.hypotheses[0].north_m)) <= 5.0
                for stem, image in hyps.images.items() if stem in poses and image.hypotheses]  # fmt: skip
        label = "learned + fine" if backend == "learned" and fine is not None else backend
        rows.append({"scenario": name, "backend": label, "images": score.images, "recall_at_1": score.recall_at_1,
                     "recall_at_5": score.recall_at_5, "heading_within": score.heading_within,
                     "top1_within_5m": float(np.mean(top1)) if top1 else 0.0,
                     "s_per_image": wall_s / max(len(hyps.images), 1)})  # fmt: skip
    return rows


def right_cell_scenario(scenario: str, step: int, seed: int, work: Path, retrieval: Path, fine: Path,
                        exif_strip: float) -> dict:  # fmt: skip
    """The fine stage given each image's right cell (the 70 m cell of the site's tiling whose centre is
    nearest the camera) on one blind site: the retriever's best placement and coarse heading in the cell,
    refined as the learned backend refines it; its inputs truth-free (the images' EXIF cameras, vertical
    vanishing points), the cell chosen and the poses scored by the truth."""
    name, truth, blind = scenario_sites(scenario, step, seed, work, exif_strip)
    site = load_site(blind, require_rasters=True)
    area = search_area(site, CrossviewConfig())
    conf = LearnedConfig(weights=str(retrieval), fine_weights=str(fine))
    backend = LearnedBackend(1, seed, conf)
    embedded = backend.satellite(area)
    backend.satellite(area, "fine")
    east, north = feature_enu_m(embedded.image, embedded.on_raster.shape)
    poses = true_poses(truth, area)
    errors = []
    t0 = time.perf_counter()
    queries = [q for q in image_queries(site) if q.stem in poses]
    for query in queries:
        view = query_view(query, conf, seed)
        if view is None:
            continue
        corners = area.cell_at(*poses[query.stem][:2]).footprint_enu_m
        (e0, n0), (e1, n1) = corners.min(axis=0), corners.max(axis=0)
        cell = (east >= e0) & (east <= e1) & (north >= n0) & (north <= n1) & embedded.on_raster
        logits = backend.retrieval_logits(view, area)
        (placed,), _ = placements(logits, dataclasses.replace(embedded, on_raster=cell), 1, conf)
        coarse = area.hypothesis(*placed, "learned")
        pose = backend.refined([coarse], view, area, logits)[0]
        e, n, true_heading = poses[query.stem]
        errors.append(
            [math.dist((h.east_m, h.north_m), (e, n)) for h in (pose, coarse)]
            + [abs(angle_diff_deg(h.heading_deg, true_heading)) for h in (pose, coarse)]
        )
    wall_s = time.perf_counter() - t0
    err = np.array(errors)
    return {"scenario": name, "images": len(err), "median_m": float(np.median(err[:, 0])),
            "median_deg": float(np.median(err[:, 2])), "within_1m": float(np.mean(err[:, 0] <= 1.0)),
            "within_2m": float(np.mean(err[:, 0] <= 2.0)), "within_5m": float(np.mean(err[:, 0] <= 5.0)),
            "coarse_median_m": float(np.median(err[:, 1])), "coarse_median_deg": float(np.median(err[:, 3])),
            "s_per_image": wall_s / max(len(err), 1)}  # fmt: skip


def table(rows: list[dict], columns: dict[str, str] = COLUMNS) -> str:
    lines = ["| " + " | ".join(columns.values()) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        cells = []
        for key in columns:
            v = r[key]
            cells.append("-" if v is None else f"{v:.3f}" if key == "scale_aligned" else f"{v:.2f}"
                         if isinstance(v, float) else str(v))  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seed", type=int, default=HELDOUT_SEEDS[0], help="the sites' seed (default the first held-out)"
    )
    parser.add_argument("--backend", nargs="+", default=["classical"], help="one row per backend, same sites")
    parser.add_argument("--exif-strip", type=float, default=0.0, help="fraction of images without EXIF")
    parser.add_argument("--gps", type=float, default=0.0, help="fraction of images with a phone GPS fix in EXIF")
    parser.add_argument("--only", nargs="*", help="scenario names to run (e.g. campus degraded-4)")
    parser.add_argument("--keep", type=Path, help="keep the sites and runs in this folder")
    parser.add_argument("--results", type=Path, help="write the table here (markdown)")
    parser.add_argument("--append", action="store_true", help="append to --results instead of replacing it")
    parser.add_argument("--retrieval", type=Path, metavar="RUN", help="measure the retriever trained in RUN instead")
    parser.add_argument("--fine", type=Path, metavar="FINE", help="with --retrieval: the fine matcher trained in "
                        "FINE, refining the retriever's placements")  # fmt: skip
    parser.add_argument("--right-cell", action="store_true", help="with --retrieval and --fine: each image given "
                        "its right cell instead of the whole area")  # fmt: skip
    parser.add_argument("--score-calibration", type=Path, metavar="CAL", help="the ensemble's calibration (satsfm "
                        "calibrate): with --retrieval, an ensemble row; in the suite: --backend ensemble")  # fmt: skip
    parser.add_argument("--weights", type=Path, metavar="RUN", help="the suite's --backend learned or ensemble: "
                        "the retriever")  # fmt: skip
    parser.add_argument("--fine-weights", type=Path, metavar="FINE", help="... and the fine matcher")
    args = parser.parse_args()
    if (args.fine or args.right_cell) and not args.retrieval or args.right_cell and not args.fine:
        parser.error("--fine needs --retrieval, and --right-cell both")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                           text=True).stdout.strip()  # fmt: skip
    models = CrossviewConfig(
        learned=LearnedConfig(weights=args.weights and str(args.weights),
                              fine_weights=args.fine_weights and str(args.fine_weights)),
        ensemble=EnsembleConfig(calibration=args.score_calibration and str(args.score_calibration)),
    )  # fmt: skip
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        for scenario, step in SCENARIOS:
            name = scenario if scenario != "degraded" else f"degraded-{step}"
            if args.only and name not in args.only:
                continue
            if args.right_cell:
                new_rows = [right_cell_scenario(scenario, step, args.seed, work, args.retrieval, args.fine,
                                                args.exif_strip)]  # fmt: skip
            elif args.retrieval:
                new_rows = retrieval_scenario(scenario, step, args.seed, work, args.retrieval, args.exif_strip,
                                              args.fine, args.score_calibration)  # fmt: skip
            else:
                sites = scenario_sites(scenario, step, args.seed, work, args.exif_strip, args.gps)
                new_rows = [run_scenario(*sites, work, backend, models) for backend in args.backend]
            rows += new_rows
            print("\n".join(json.dumps(r) for r in new_rows), flush=True)
    kind = "held-out" if args.seed in HELDOUT_SEEDS else "tuning"
    calibrated = f", calibration: {args.score_calibration}" if args.score_calibration else ""
    fine = f", fine: {args.fine}" if args.fine else ""
    what = (f"The fine stage ({args.retrieval}{fine}) given the right cell" if args.right_cell
            else f"Cross-view retrieval (learned: {args.retrieval}{fine}{calibrated})" if args.retrieval
            else "Scenario suite")  # fmt: skip
    gps = f", a GPS fix in the EXIF of {100 * args.gps:.0f}% of the images" if args.gps else ""
    header = (f"{what}, {kind} seed {args.seed}, truth-free (reference/ and site.json "
              f"withheld), EXIF stripped from {100 * args.exif_strip:.0f}% of the images{gps}; commit {commit}"
              f"{' with uncommitted changes' if dirty else ''}, {time.strftime('%Y-%m-%d')}.")  # fmt: skip
    columns = FINE_COLUMNS if args.right_cell else RETRIEVAL_COLUMNS if args.retrieval else COLUMNS
    text = header + "\n\n" + table(rows, columns) + "\n"
    print(text)
    if args.results:
        args.results.parent.mkdir(parents=True, exist_ok=True)
        before = args.results.read_text() + "\n" if args.append and args.results.exists() else ""
        args.results.write_text(before + text)


if __name__ == "__main__":
    main()
