"""Benchmark the synthetic site generator: render time per ground image and generation time per site.

Run by hand (not a test):

    python benchmarks/synth_bench.py [--scenarios campus two-zones ...] [--images N] [--out bench.json]

Set ``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1`` to measure one core (the target: <= 0.5 s per 640x480 image).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from satsfm.synthetic.config import DEFAULT_IMAGES, SynthConfig
from satsfm.synthetic.generate import GROUND_SUN, make_scene, sample_cameras, synthesize_site
from satsfm.synthetic.render import PinholeCamera, Renderer


def render_times_s(conf: SynthConfig, n_renders: int) -> np.ndarray:
    """Wall time of ``n_renders`` ground renders of the site's cameras (textures cached after the first)."""
    conf = conf.validated()
    scene = make_scene(conf)
    renderer = Renderer(scene, GROUND_SUN)
    camera = PinholeCamera.from_hfov(conf.width, conf.height, conf.hfov_deg)
    samples = sample_cameras(conf, scene.layout)[:n_renders]
    renderer.render(camera, samples[0].cam_from_grid, samples[0].center)  # warm the texture caches
    times = []
    for cam in samples:
        t0 = time.perf_counter()
        renderer.render(camera, cam.cam_from_grid, cam.center)
        times.append(time.perf_counter() - t0)
    return np.array(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["campus", "two-zones", "degraded", "sparse"])
    parser.add_argument("--images", type=int, help="images per site (default: each scenario's default)")
    parser.add_argument("--renders", type=int, default=20, help="renders timed per scenario")
    parser.add_argument("--out", type=Path, help="write the table as JSON here too")
    args = parser.parse_args()

    rows = []
    for scenario in args.scenarios:
        conf = SynthConfig(scenario=scenario, n_images=args.images, degraded_step=2 if scenario == "degraded" else 0)
        times = render_times_s(conf, args.renders)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            synthesize_site(conf, Path(tmp) / f"synth-{scenario}")
            site_s = time.perf_counter() - t0
        n_images = args.images or DEFAULT_IMAGES[scenario]
        rows.append(
            {
                "scenario": scenario,
                "images": n_images,
                "render_median_s": float(np.median(times)),
                "render_max_s": float(times.max()),
                "site_s": site_s,
                "site_per_image_s": site_s / n_images,
            }
        )
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}")  # fmt: skip
    print("| scenario | images | render median s | render max s | site s | site s/image |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scenario']} | {r['images']} | {r['render_median_s']:.3f} | {r['render_max_s']:.3f} | "
              f"{r['site_s']:.1f} | {r['site_per_image_s']:.2f} |")  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
