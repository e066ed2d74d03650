"""Phone GPS fused with real SfM: the Lund walk (``../shared/data/lund``, 29 phone photos with EXIF GPS,
no satellite raster) with a fraction of its fixes moved 50-500 m away, ``satsfm run --backend gps`` on
that copy, and every aligned position measured against the ORIGINAL fix (the photos' own GPS, 5-10 m
off the truth itself: no better reference exists here), ours beside the baseline (the SfM model aligned
to the same fixes by pycolmap's robust similarity) and beside the fixes as given.

    python benchmarks/gps_lund.py [--fraction 0.3] [--seed 0] [--keep DIR] [--results benchmarks/results/gps.md]

The copy's EXIF is rewritten in place of the original segment (``satsfm.gps.exif.with_fix``): the
pixels are the original's, byte for byte.
"""

from __future__ import annotations

import argparse
import io
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

from satsfm.crossview.config import CrossviewConfig
from satsfm.geo.enu import LocalEnu
from satsfm.gps.exif import GpsFix, read_gps, with_fix
from satsfm.io.submission import read_predictions
from satsfm.run import RunConfig, run

LUND = Path(__file__).resolve().parents[2] / "shared" / "data" / "lund"


def corrupted_copy(src: Path, out: Path, fraction: float, seed: int,
                   range_m: tuple[float, float] = (50.0, 500.0)) -> tuple[dict[str, GpsFix], set[str]]:  # fmt: skip
    """``out/ground/``: the photos of ``src`` with the GPS fix of a seeded ``fraction`` of them moved
    ``range_m`` away in a uniform direction; returns every photo's original fix and the moved stems."""
    rng = np.random.default_rng(seed)
    paths = sorted(src.glob("*.jpg"))
    moved = {paths[i].stem for i in rng.choice(len(paths), int(round(fraction * len(paths))), replace=False)}
    (out / "ground").mkdir(parents=True)
    original = {}
    for path in paths:
        data = path.read_bytes()
        with Image.open(io.BytesIO(data)) as image:
            fix, note = read_gps(image)
            if fix is None:
                raise SystemExit(f"{path}: {note}")
            original[path.stem] = fix
        if path.stem in moved:
            distance_m, bearing = rng.uniform(*range_m), rng.uniform(0.0, 2 * np.pi)
            lat, lon, _ = LocalEnu(fix.lat_deg, fix.lon_deg).lla_from_enu(
                [distance_m * np.sin(bearing), distance_m * np.cos(bearing), 0.0])  # fmt: skip
            data = with_fix(data, GpsFix(float(lat), float(lon)))
        (out / "ground" / path.name).write_bytes(data)
    return original, moved


def errors_m(pred_dir: Path, original: dict[str, GpsFix]) -> dict[str, float]:
    """Per stem, the horizontal distance of its prediction from its original fix, metres."""
    preds = read_predictions(pred_dir)
    out = {}
    for stem, fix in original.items():
        if stem in preds:
            east, north, _ = LocalEnu(fix.lat_deg, fix.lon_deg).enu_from_lla(preds[stem].lat_deg, preds[stem].lon_deg)
            out[stem] = float(np.hypot(east, north))
    return out


def summary(errors: dict[str, float], moved: set[str], n: int) -> dict[str, float | int]:
    def median(stems: list[str]) -> float:
        return float(np.median([errors[s] for s in stems])) if stems else float("nan")

    kept = [s for s in errors if s not in moved]
    return {"submitted": len(errors), "of": n, "median_all_m": median(list(errors)),
            "median_moved_m": median([s for s in errors if s in moved]), "median_kept_m": median(kept),
            "p90_all_m": float(np.percentile(list(errors.values()), 90))}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fraction", type=float, default=0.3, help="fraction of the fixes moved away")
    parser.add_argument("--seed", type=int, default=0, help="which fixes move, and where")
    parser.add_argument("--keep", type=Path, help="keep the copy and the run in this folder")
    parser.add_argument("--results", type=Path, help="write the table here (markdown)")
    args = parser.parse_args()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        site = work / "lund-gps"
        original, moved = corrupted_copy(LUND, site, args.fraction, args.seed)
        t0 = time.perf_counter()
        run(site, work / "run", RunConfig(crossview=CrossviewConfig(backend="gps")))
        wall_s = time.perf_counter() - t0
        rows = {
            "satsfm (gps backend, KDE consensus)": summary(errors_m(work / "run" / "submission" / site.name,
                                                                    original), moved, len(original)),
            "baseline (pycolmap robust Sim3 to the fixes)": summary(
                errors_m(work / "run" / "baseline" / "submission" / site.name, original), moved, len(original)),
            "the fixes as given": summary(errors_m(work / "run" / "crossview" / "submission" / site.name, original),
                                          moved, len(original)),
        }  # fmt: skip
    print(json.dumps(rows, indent=1))
    header = (f"Lund (29 real phone photos), {len(moved)} of {len(original)} EXIF GPS fixes moved 50-500 m away "
              f"(seed {args.seed}), `satsfm run --backend gps` on the copy ({wall_s:.0f} s, 2 threads); horizontal "
              f"distance from each photo's ORIGINAL fix; commit {commit}, {time.strftime('%Y-%m-%d')}.")  # fmt: skip
    lines = [header, "", "| | submitted | median all m | median moved m | median kept m | P90 all m |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for name, r in rows.items():
        lines.append(f"| {name} | {r['submitted']}/{r['of']} | {r['median_all_m']:.2f} | {r['median_moved_m']:.2f} "
                     f"| {r['median_kept_m']:.2f} | {r['p90_all_m']:.2f} |")  # fmt: skip
    text = "\n".join(lines) + "\n"
    print(text)
    if args.results:
        args.results.write_text(text)


if __name__ == "__main__":
    main()
