"""Benchmark the SfM stage: wall time per step on synthetic sites of 100 and 300 images.

Run by hand (not a test), on an idle machine:

    python benchmarks/sfm_bench.py [--sizes 100 300] [--threads 2] [--priors] [--out bench.json]

``--priors`` also runs each site with ground-truth-plus-noise pose priors (3 m, 5 deg), which adds
spatial pairs and cuts retrieval to a top-5: the effect of good cross-view priors on pair counts and
matching time. Target: the 300-image site in under 15 minutes end to end on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from satsfm import sfm
from satsfm.sfm.pairs import PosePrior
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.generate import load_site_record, synthesize_site


def noisy_priors(record: dict, rng: np.random.Generator) -> dict[str, PosePrior]:
    priors = {}
    for stem, im in record["images"].items():
        east, north = np.asarray(im["center_grid_m"][:2]) + rng.normal(0, 3.0, 2)
        priors[stem] = PosePrior(float(east), float(north), im["heading_grid_deg"] + rng.normal(0, 5.0))
    return priors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 300])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--priors", action="store_true")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            site = synthesize_site(SynthConfig(scenario="large", n_images=n, seed=0), Path(tmp) / f"synth-large-{n}")
            record, _ = load_site_record(site)
            variants = [("retrieval", None)]
            if args.priors:
                variants.append(("priors", noisy_priors(record, np.random.default_rng(1))))
            for name, priors in variants:
                t0 = time.perf_counter()
                result = sfm.run(site, Path(tmp) / f"run-{n}-{name}", sfm.SfmConfig(num_threads=args.threads),
                                 priors=priors)  # fmt: skip
                rows.append({"images": n, "pairs_from": name, "wall_s": round(time.perf_counter() - t0, 1),
                             "registered": result.summary["num_registered"],
                             "submodels": [s["num_images"] for s in result.summary["submodels"]],
                             **result.summary["counts"], **result.summary["timings_s"]})  # fmt: skip
                print(json.dumps(rows[-1]))
    columns = ["images", "pairs_from", "pairs", "verified_pairs", "features_s", "pairs_s", "matches_s", "mapping_s",
               "wall_s", "registered"]  # fmt: skip
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for r in rows:
        print("| " + " | ".join(str(r[c]) for c in columns) + " |")
    if args.out:
        args.out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
