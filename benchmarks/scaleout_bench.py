"""Cross-view throughput: one site's images (the classical matcher, with the site's SfM gravity and ground)
in this process, in 2 worker processes of this machine (``satsfm run``'s default here), then as Ray tasks
on a local cluster of 1 and of 2 CPUs; images per second, the speed-up of 2 Ray workers over 1 and of the
2 processes over this one, and whether every run wrote the same hypotheses.

Run by hand (not a test), on a machine otherwise idle:

    python benchmarks/scaleout_bench.py [--images 60] [--seed 0] [--results benchmarks/results/scaleout.md]

The site is ``satsfm synth campus`` (a tuning seed); its SfM runs once, before the timed runs.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

from satsfm import sfm
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.executor import LocalExecutor, PoolExecutor
from satsfm.scaleout import RayExecutor
from satsfm.sfm.submodel import read_submodels
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.generate import synthesize_site


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--images", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--results", type=Path, help="write the table here (markdown)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        site = synthesize_site(SynthConfig(scenario="campus", n_images=args.images, seed=args.seed), work / "site")
        sfm.run(site, work / "sfm-run")
        submodels = read_submodels(work / "sfm-run")
        rows = []
        for label, workers in (("this process", None), ("2 processes", 0), ("Ray, 1 worker", 1), ("Ray, 2 workers", 2)):
            out = work / f"run-{workers}"
            t0 = time.perf_counter()
            if not workers:
                executor = LocalExecutor() if workers is None else PoolExecutor(2)
                crossview_run(site, out, submodels=submodels, executor=executor)
            else:
                with RayExecutor(workers=workers) as executor:
                    t0 = time.perf_counter()  # the cluster's start is not the images'
                    crossview_run(site, out, submodels=submodels, executor=executor)
            seconds = time.perf_counter() - t0
            rows.append((label, workers, seconds, (out / "crossview" / "hypotheses.json").read_bytes()))
            print(f"{label}: {seconds:.1f} s, {args.images / seconds:.2f} images/s", flush=True)
    here, pool, one, two = (row[2] for row in rows)
    same = len({r[3] for r in rows}) == 1
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    lines = [
        f"Cross-view throughput, classical backend, campus of {args.images} views (seed {args.seed}) with its SfM "
        f"gravity and ground; {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}); commit {commit}, "
        f"{time.strftime('%Y-%m-%d')}. Command: `python benchmarks/scaleout_bench.py --images {args.images}`.",
        "",
        "| where the images run | seconds | images / s |",
        "|---|---|---|",
        *(f"| {label} | {s:.1f} | {args.images / s:.2f} |" for label, _, s, _ in rows),
        "",
        f"Speed-up of 2 Ray workers over 1: {one / two:.2f}x (target >= 1.7x); of 2 processes over this one: "
        f"{here / pool:.2f}x. Hypotheses identical across the four runs: {'yes' if same else 'NO'}.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.results:
        args.results.parent.mkdir(parents=True, exist_ok=True)
        args.results.write_text(text)


if __name__ == "__main__":
    main()
