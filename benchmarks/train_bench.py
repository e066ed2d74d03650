"""The learned retriever's cost on this machine: a training collection made (``satsfm synth --seeds``, training
seeds, campus and degraded step 4 mixed, two generators at a time), ``satsfm train retrieval --preset
cpu-tiny`` on it, then its inference on a 420 m search area once the satellite is embedded (seconds per
image on one core, and the process's peak memory). Writes the table to ``--results``.

Run by hand (not a test), on a machine otherwise idle:

    python benchmarks/train_bench.py [--out DIR] [--campus 100-109] [--degraded 108-117] [--epochs N] [--model fine]
                                     [--results benchmarks/results/train.md]

The trained run stays in ``DIR/run`` for ``benchmarks/heldout.py --retrieval DIR/run``. ``--model fine``
trains the fine matcher into ``DIR/fine`` instead and times the inference of the retriever already in
``DIR/run`` with its top 5 refined (``--inference-only --fine DIR/fine`` times that alone).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

SATSFM = [sys.executable, "-m", "satsfm"]


def timed(commands: list[list[str]], parallel: int = 1) -> float:
    """Run the commands, ``parallel`` at a time; their wall time, seconds."""
    t0 = time.perf_counter()
    pending = list(commands)
    running: list[subprocess.Popen] = []
    while pending or running:
        while pending and len(running) < parallel:
            running.append(subprocess.Popen(pending.pop(0), stdout=subprocess.DEVNULL))
        running[0].wait()
        if running[0].returncode:
            raise SystemExit(f"failed: {' '.join(running[0].args)}")
        running.pop(0)
    return time.perf_counter() - t0


def inference(run: Path, work: Path, fine: Path | None = None) -> tuple[float, float, float, float]:
    """Seconds to embed a 420 m search area, seconds per image after it on one thread (each image's pitch
    and roll from its vertical vanishing point, as without SfM; and given, as SfM gives them: a level
    camera, the cost the same at any pitch), the process's peak MiB; with ``fine``, each image's top 5
    placements refined by that fine matcher."""
    code = f"""
import dataclasses, resource, time
from satsfm.crossview.backends import make_backend
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.pipeline import image_queries, search_area
from satsfm.io.site import load_site
from satsfm.learned.config import LearnedConfig
site = load_site({str(work / "area-420")!r}, require_rasters=True)
fine = {None if fine is None else str(fine)!r}
conf = CrossviewConfig(backend="learned", learned=LearnedConfig(weights={str(run)!r}, fine_weights=fine, threads=1))
backend, area = make_backend(conf), search_area(site, conf)
t0 = time.perf_counter()
for model_name in backend.trained:
    backend.satellite(area, model_name)
embed = time.perf_counter() - t0
queries = image_queries(site)
t0 = time.perf_counter()
for q in queries:
    backend.localize(q, area)
per_image = (time.perf_counter() - t0) / len(queries)
t0 = time.perf_counter()
for q in queries:
    backend.localize(dataclasses.replace(q, gravity_pitch_roll_deg=(0.0, 0.0)), area)
with_gravity = (time.perf_counter() - t0) / len(queries)
print(embed, per_image, with_gravity, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    embed, per_image, with_gravity, peak = map(float, out.split()[-4:])
    return embed, per_image, with_gravity, peak


def _commit() -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("train-bench"))
    parser.add_argument("--campus", default="100-109", help="campus seeds (training seeds: not tuning, not held out)")
    parser.add_argument("--degraded", default="108-117", help="degraded --step 4 seeds")
    parser.add_argument("--epochs", type=int, help="passes over the training images (default: the preset's)")
    parser.add_argument("--results", type=Path)
    parser.add_argument("--model", choices=("retrieval", "fine"), default="retrieval", help="which model to train")
    parser.add_argument("--fine", type=Path, help="with --inference-only: refine with the fine matcher trained here")
    parser.add_argument(
        "--inference-only",
        action="store_true",
        help="time the inference of the run already in --out, appended to --results",
    )
    args = parser.parse_args()
    if args.inference_only:
        embed_s, per_image_s, gravity_s, peak_mib = inference(args.out / "run", args.out, args.fine)
        refined = f" --fine {args.fine}`, the top 5 refined by the fine matcher" if args.fine else "`"
        text = (f"Inference remeasured at commit {_commit()}, {time.strftime('%Y-%m-%d')} "
                f"(`python benchmarks/train_bench.py --inference-only{refined}): embedding {embed_s:.1f} s, per image "
                f"{per_image_s:.2f} s with the vanishing point, {gravity_s:.2f} s with pitch and roll given, "
                f"peak memory {peak_mib:.0f} MiB.\n")  # fmt: skip
        print(text)
        if args.results:
            args.results.write_text(args.results.read_text() + "\n" + text)
        return
    sites = args.out / "sites"
    commands = []
    for scenario, seeds, extra in (("campus", args.campus, []), ("degraded", args.degraded, ["--step", "4"])):
        first, _, last = seeds.partition("-")
        for seed in range(int(first), int(last or first) + 1):  # one command per site, two at a time
            commands.append([*SATSFM, "synth", scenario, *extra, "--seed", str(seed),
                             "--out", str(sites / f"{scenario}-{seed}")])  # fmt: skip
    data_s = timed(commands, parallel=2)
    run_dir = args.out / ("run" if args.model == "retrieval" else "fine")
    epochs = [] if args.epochs is None else ["--epochs", str(args.epochs)]
    train_s = timed([[*SATSFM, "train", args.model, "--sites", str(sites), "--out", str(run_dir),
                      "--preset", "cpu-tiny", *epochs]])  # fmt: skip
    with (run_dir / "metrics.csv").open() as f:
        last = list(csv.DictReader(f))[-1]
    crop_m = json.loads((run_dir / "config.json").read_text())["train"]["crop_m"]
    timed([[*SATSFM, "synth", "campus", "--seed", "110", "--images", "10", "--half-extent", "210",
            "--out", str(args.out / "area-420")]])  # fmt: skip
    fine = run_dir if args.model == "fine" else None
    embed_s, per_image_s, gravity_s, peak_mib = inference(args.out / "run", args.out, fine)
    what, target = ("retriever", "0.2") if fine is None else ("fine matcher", "1, its top 5 refined")
    commit = _commit()
    text = "\n".join([
        f"The learned {what}'s cost, {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}); commit "
        f"{commit}, {time.strftime('%Y-%m-%d')}. Command: `python benchmarks/train_bench.py"
        f"{'' if fine is None else ' --model fine'}`.",
        "",
        "| step | seconds |",
        "|---|---|",
        f"| training collection: {len(commands)} sites (campus {args.campus}, degraded step 4 {args.degraded}) "
        f"| {data_s:.0f} |",
        f"| `satsfm train {args.model} --preset cpu-tiny` ({last['epoch']} epochs, {last['steps']} steps) "
        f"| {train_s:.0f} |",
        f"| both (target <= 1800) | {data_s + train_s:.0f} |",
        f"| embedding a 420 m search area (once per site) | {embed_s:.1f} |",
        f"| inference per image, one core, after it (target <= {target}): pitch and roll from the vanishing point "
        f"| {per_image_s:.2f} |",
        f"| ... pitch and roll given (SfM's gravity) | {gravity_s:.2f} |",
        "",
        f"Last epoch: training loss {float(last['train_loss']):.3f}, validation loss {float(last['val_loss']):.3f}, "
        f"validation samples placed within 5 m and 22.5 deg in their {crop_m:g} m crop "
        f"{100 * float(last['val_within_5m']):.0f}%. Peak memory of the inference process: {peak_mib:.0f} MiB.",
    ]) + "\n"  # fmt: skip
    print(text)
    if args.results:
        args.results.parent.mkdir(parents=True, exist_ok=True)
        args.results.write_text(text)


if __name__ == "__main__":
    main()
