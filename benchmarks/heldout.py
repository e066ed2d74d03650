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
recall@1 and @5 of a cell holding the camera and the share whose best right hypothesis' heading is within
22.5 deg (``satsfm.evaluation.retrieval``), and seconds per image:

    python benchmarks/heldout.py --retrieval RUN --only campus degraded-4 --results benchmarks/results/retrieval.md
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from satsfm.crossview.pipeline import CrossviewConfig
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.evaluation.retrieval import score_retrieval
from satsfm.evaluation.summaries import evaluate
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


def run_scenario(name: str, truth: Path, blind: Path, work: Path, backend: str) -> dict:
    """``satsfm run`` of one backend on a blind site, scored against its truth."""
    out = work / name / f"run-{backend}"
    t0 = time.perf_counter()
    run(blind, out, RunConfig(crossview=CrossviewConfig(backend=backend)))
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


def retrieval_scenario(scenario: str, step: int, seed: int, work: Path, weights: Path, exif_strip: float) -> list[dict]:
    """The learned and the classical cross-view stage on one blind site, scored as retrieval."""
    name, truth, blind = scenario_sites(scenario, step, seed, work, exif_strip)
    rows = []
    for backend in ("learned", "classical"):
        cv_conf = CrossviewConfig(backend=backend, learned=LearnedConfig(weights=str(weights)))
        t0 = time.perf_counter()
        hyps = crossview_run(blind, work / name / f"crossview-{backend}", cv_conf)
        wall_s = time.perf_counter() - t0
        score = score_retrieval(hyps, truth, cv_conf)
        rows.append({"scenario": name, "backend": backend, "images": score.images, "recall_at_1": score.recall_at_1,
                     "recall_at_5": score.recall_at_5, "heading_within": score.heading_within,
                     "s_per_image": wall_s / max(len(hyps.images), 1)})  # fmt: skip
    return rows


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
    args = parser.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                           text=True).stdout.strip()  # fmt: skip
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        for scenario, step in SCENARIOS:
            name = scenario if scenario != "degraded" else f"degraded-{step}"
            if args.only and name not in args.only:
                continue
            if args.retrieval:
                new_rows = retrieval_scenario(scenario, step, args.seed, work, args.retrieval, args.exif_strip)
            else:
                sites = scenario_sites(scenario, step, args.seed, work, args.exif_strip, args.gps)
                new_rows = [run_scenario(*sites, work, backend) for backend in args.backend]
            rows += new_rows
            print("\n".join(json.dumps(r) for r in new_rows), flush=True)
    kind = "held-out" if args.seed in HELDOUT_SEEDS else "tuning"
    what = f"Cross-view retrieval (learned: {args.retrieval})" if args.retrieval else "Scenario suite"
    gps = f", a GPS fix in the EXIF of {100 * args.gps:.0f}% of the images" if args.gps else ""
    header = (f"{what}, {kind} seed {args.seed}, truth-free (reference/ and site.json "
              f"withheld), EXIF stripped from {100 * args.exif_strip:.0f}% of the images{gps}; commit {commit}"
              f"{' with uncommitted changes' if dirty else ''}, {time.strftime('%Y-%m-%d')}.")  # fmt: skip
    text = header + "\n\n" + table(rows, RETRIEVAL_COLUMNS if args.retrieval else COLUMNS) + "\n"
    print(text)
    if args.results:
        args.results.parent.mkdir(parents=True, exist_ok=True)
        before = args.results.read_text() + "\n" if args.append and args.results.exists() else ""
        args.results.write_text(before + text)


if __name__ == "__main__":
    main()
