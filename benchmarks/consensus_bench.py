"""Benchmark consensus + alignment with splits: many submodels of levelled cameras with simulated hypotheses.

Run by hand (not a test):

    python benchmarks/consensus_bench.py [--submodels 100] [--images 100] [--k 5]

Target: 10,000 images in 100 submodels in <= 5 s on 2 cores. Hypotheses per image: top-1 true with
p = 0.6 (3 m, 5 deg noise), else uniform over 400 m, the truth at a lower rank for half of those.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from satsfm.alignment.split import align_with_splits
from satsfm.consensus.kde import Hypotheses
from satsfm.geo.angles import wrap_deg
from satsfm.geo.similarity import Similarity


def simulated_submodel(rng: np.random.Generator, n: int, k: int):
    s = np.linspace(0, 1, n)
    q = np.stack([12 * np.cos(2 * np.pi * s), 9 * np.sin(2 * np.pi * s)], -1) + rng.normal(0, 0.05, (n, 2))
    yaw = rng.uniform(-180, 180, n)
    truth = Similarity.from_yaw(rng.uniform(0.5, 5), rng.uniform(-180, 180), rng.uniform(-500, 500, 2))
    true_p, true_h = truth.apply(q), truth.heading_deg(yaw)
    en = rng.uniform(-200, 200, (n, k, 2)) + truth.translation
    hd = rng.uniform(-180, 180, (n, k))
    good = rng.uniform(size=n) < 0.6
    en[good, 0] = true_p[good] + rng.normal(0, 3, (good.sum(), 2))
    hd[good, 0] = true_h[good] + rng.normal(0, 5, good.sum())
    late = ~good & (rng.uniform(size=n) < 0.5)
    rank = rng.integers(1, k, n)
    en[late, rank[late]] = true_p[late] + rng.normal(0, 3, (late.sum(), 2))
    hd[late, rank[late]] = true_h[late]
    return q, yaw, Hypotheses(en, wrap_deg(hd)), true_p


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--submodels", type=int, default=100)
    parser.add_argument("--images", type=int, default=100)
    parser.add_argument("--k", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    data = [simulated_submodel(rng, args.images, args.k) for _ in range(args.submodels)]
    t0 = time.perf_counter()
    results = [align_with_splits(q, yaw, hyps) for q, yaw, hyps, _ in data]
    elapsed = time.perf_counter() - t0
    errors = []
    for (q, _, _, true_p), parts in zip(data, results, strict=True):
        for part in parts:
            if part.similarity is not None:
                errors.append(np.linalg.norm(part.similarity.apply(q[part.images]) - true_p[part.images], axis=1))
    errors = np.concatenate(errors)
    print(f"{args.submodels} submodels x {args.images} images (K = {args.k}): {elapsed:.2f} s, "
          f"median error {np.median(errors):.2f} m, P90 {np.percentile(errors, 90):.2f} m")  # fmt: skip


if __name__ == "__main__":
    main()
