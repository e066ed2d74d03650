"""The scenario suite: campus, two-zones, degraded 0-4 and sparse, each synthesized and run end to end;
one table of accuracy and time per scenario, ours against the top-1 baseline.

Run by hand (not a test):

    python benchmarks/scenario_suite.py [--backend classical|simulated] [--images 40] [--out suite.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from satsfm.crossview.pipeline import CrossviewConfig
from satsfm.run import RunConfig, run
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.generate import synthesize_site

SCENARIOS = [("campus", 0), ("two-zones", 0), *(("degraded", step) for step in range(5)), ("sparse", 0)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="classical")
    parser.add_argument("--images", type=int, help="images per site (default: each scenario's own)")
    parser.add_argument("--out", type=Path, help="write the rows as JSON here too")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scenario, step in SCENARIOS:
            name = scenario if scenario != "degraded" else f"degraded-{step}"
            conf = SynthConfig(scenario=scenario, degraded_step=step, n_images=args.images, loop_fraction=0.5
                               if scenario in ("campus", "degraded") else 1.0)  # fmt: skip
            site = synthesize_site(conf, Path(tmp) / name / "site")
            t0 = time.perf_counter()
            summary = run(site, Path(tmp) / name / "run", RunConfig(crossview=CrossviewConfig(backend=args.backend)))
            ev, images, medians = summary["eval"], summary["eval"]["images"], summary["eval"]["median_error_m"]
            rows.append({
                "scenario": name, "images": images["input"], "sfm_registered": images["sfm_registered"],
                "ours_median_m": medians["ours"], "robust_median_m": medians["robust"],
                "faildet_median_m": medians["faildet"], "faildet_images": images["faildet"],
                "top1_within_5m": ev["fraction_within_5m_ours"], "final_within_5m": ev["fraction_within_5m"],
                "p90_m": ev["p90_error_m"], "baseline_p90_m": ev["baseline"]["p90_error_m"],
                "scale_aligned": ev["scale"]["aligned"], "submodels": ev["submodels"]["sfm"],
                "wall_s": round(time.perf_counter() - t0, 1),
            })  # fmt: skip
            print(json.dumps(rows[-1]))
    columns = list(rows[0])
    print(f"backend {args.backend}")
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for r in rows:
        print("| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r.values()) + " |")
    if args.out:
        args.out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
