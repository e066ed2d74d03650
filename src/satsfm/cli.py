"""The ``satsfm`` command line. Errors the user caused print one line and exit with code 2."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from satsfm import __version__
from satsfm.errors import SatsfmError

log = logging.getLogger("satsfm")


def _cmd_score(args: argparse.Namespace) -> int:
    from satsfm.evaluation.cvgl import score_site
    from satsfm.io.jsonfile import write_json

    score = score_site(args.site_dir, args.pred_dir, heading_convention=args.heading_convention)
    if score.n_simulated:
        print(f"warning: {score.n_simulated} of these predictions come from a SIMULATION (the simulated backend "
              "draws its hypotheses from reference/): the scores below are not a localization result",
              file=sys.stderr)  # fmt: skip
    print(f"site {score.site}: {score.n_scored}/{score.n_reference} images scored, {len(score.missing)} missing")
    if score.missing:
        print(f"  missing: {', '.join(score.missing[:5])}{' ...' if len(score.missing) > 5 else ''}")
    if score.n_scored:
        print(
            f"  horizontal error: P90 {score.p90_error_m:.2f} m, median {score.median_error_m:.2f} m, "
            f"within 5 m {100 * score.fraction_within_5m:.1f}% of {score.n_reference}"
        )
    if score.n_heading_scored:
        print(
            f"  heading error:    P90 {score.p90_heading_error_deg:.2f} deg, "
            f"median {score.median_heading_error_deg:.2f} deg ({score.n_heading_scored} images)"
        )
    if args.json:
        print(f"  written: {write_json(args.json, score.to_dict())}")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from satsfm.io.site import load_site, summarize_site

    summary = summarize_site(load_site(args.site_dir))
    print(f"site {summary.name}: {summary.n_images} images, {summary.n_references} with reference metadata")
    for r in summary.rasters:
        print(
            f"  raster {r.name}: {r.width}x{r.height} px, {r.bands} band(s) {r.dtype}, {r.crs}, "
            f"GSD {r.gsd_m[0]:.3f} x {r.gsd_m[1]:.3f} m, "
            f"centre ({r.center_lat_lon[0]:.6f}, {r.center_lat_lon[1]:.6f}), "
            f"{r.n_references_inside}/{summary.n_references} reference cameras inside"
        )
    if not summary.rasters:
        print("  no satellite raster")
    return 0


def _cmd_synth(args: argparse.Namespace) -> int:
    from satsfm.synthetic.config import SynthConfig
    from satsfm.synthetic.generate import synthesize_site
    from satsfm.synthetic.ortho import OrthoLook

    conf = SynthConfig(
        scenario=args.scenario,
        seed=args.seed,
        n_images=args.images,
        degraded_step=args.step,
        loop_fraction=args.loop_fraction,
        width=args.width,
        height=args.height,
        hfov_deg=args.hfov,
        half_extent_m=args.half_extent,
        gsd_m=args.gsd,
        ortho=OrthoLook(lean_deg=args.ortho_lean),
        cameras=args.cameras,
        exif_strip_fraction=args.exif_strip,
    )
    out = synthesize_site(conf, args.out, overwrite=args.overwrite, heldout=args.heldout)
    print(f"synthetic {conf.scenario} site written to {out}")
    return 0


def _cmd_sfm(args: argparse.Namespace) -> int:
    from satsfm import sfm
    from satsfm.sfm.pipeline import read_priors

    conf = sfm.SfmConfig(
        num_neighbors=args.neighbors,
        num_threads=args.threads,
        max_image_size=args.max_image_size,
        doppelganger=args.doppelganger,
        seed=args.seed,
    )
    priors = read_priors(args.priors) if args.priors else None
    result = sfm.run(args.site_dir, args.out, conf, priors=priors, calibration=args.calibration)
    sizes = ", ".join(str(len(s.images)) for s in result.submodels) or "none"
    print(f"{result.summary['num_registered']}/{result.summary['num_images']} images registered in "
          f"{len(result.submodels)} submodel(s) ({sizes}); results in {result.out_dir}")  # fmt: skip
    return 0


def _add_calibration_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--calibration", type=Path, help="JSON of known intrinsics per image or camera (README: "
                   "Cameras), used as given; the other cameras come from EXIF and SfM")  # fmt: skip


def _add_crossview_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--backend", default="classical", help="cross-view backend: classical | simulated (default classical)"
    )
    p.add_argument("--top-k", type=int, default=5, help="cross-view hypotheses per image (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated backend (default 0)")
    g = p.add_argument_group("simulated backend (a simulation from reference/, for experiments)")
    g.add_argument("--sim-outlier-rate", type=float, default=0.2, help="top-1 uniform outlier probability")
    g.add_argument("--sim-doppel-rate", type=float, default=0.0, help="top-1 look-alike-place outlier probability")
    g.add_argument("--sim-sigma-m", type=float, default=3.0, help="position noise of true hypotheses, m")
    g.add_argument("--sim-sigma-deg", type=float, default=5.0, help="heading noise of true hypotheses, deg")
    g.add_argument("--sim-topk-recall", type=float, default=0.5, help="P(true pose among the lower ranks | outlier)")


def _crossview_config(args: argparse.Namespace):
    from satsfm.crossview.pipeline import CrossviewConfig

    settings = {}
    if args.backend == "simulated":
        settings = {
            "outlier_rate": args.sim_outlier_rate,
            "doppel_rate": args.sim_doppel_rate,
            "sigma_m": args.sim_sigma_m,
            "sigma_deg": args.sim_sigma_deg,
            "topk_recall": args.sim_topk_recall,
        }
    return CrossviewConfig(backend=args.backend, top_k=args.top_k, seed=args.seed, backend_settings=settings)


def _cmd_crossview(args: argparse.Namespace) -> int:
    from satsfm.crossview.pipeline import run
    from satsfm.sfm.submodel import read_submodels

    submodels = read_submodels(args.out) if (Path(args.out) / "sfm" / "summary.json").exists() else []
    hyps = run(args.site_dir, args.out, _crossview_config(args), submodels=submodels, calibration=args.calibration)
    label = " (SIMULATED from reference/)" if args.backend == "simulated" else ""
    registered = {Path(im.name).stem for sub in submodels for im in sub.images} & set(hyps.images)
    print(f"{len(hyps.images)} images localized by {args.backend}{label}, top-{args.top_k} hypotheses each "
          f"({len(registered)} registered in {Path(args.out) / 'sfm'}: pitch, roll and ground from there); "
          f"results in {Path(args.out) / 'crossview'}")  # fmt: skip
    return 0


def _cmd_align(args: argparse.Namespace) -> int:
    from satsfm.alignment.pipeline import run
    from satsfm.alignment.split import AlignConfig

    poses = run(args.out, AlignConfig(outlier_threshold_m=args.outlier_threshold))
    aligned = sum(p.status == "aligned" for p in poses.values())
    print(f"{len(poses)} images geo-localized ({aligned} aligned through SfM); submission in "
          f"{Path(args.out) / 'submission'}")  # fmt: skip
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from satsfm.run import RunConfig, run
    from satsfm.sfm import SfmConfig

    conf = RunConfig(crossview=_crossview_config(args), sfm=SfmConfig(num_threads=args.threads),
                     resolve_doppelgangers=not args.single_pass, priors_for_sfm=args.priors_for_sfm,
                     calibration=None if args.calibration is None else str(args.calibration))  # fmt: skip
    summary = run(args.site_dir, args.out, conf)
    if "eval" in summary:
        print((Path(args.out) / "eval" / "tables.md").read_text())
    print(f"results in {args.out} (submission: {Path(args.out) / 'submission'})")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from satsfm.run import demo

    report = demo(args.out, backend=args.backend, n_images=args.images, half_extent_m=args.half_extent)
    run_dir = report.parent
    if (run_dir / "eval" / "tables.md").exists():
        print((run_dir / "eval" / "tables.md").read_text())
    print(f"report: {report}")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from satsfm.evaluation.summaries import evaluate

    evaluate(args.out, args.site)
    print((Path(args.out) / "eval" / "tables.md").read_text())
    print(f"written: {Path(args.out) / 'eval'} (summaries.json, per_image.csv, tables.md, cdf.png)")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors, like every other satsfm error."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="satsfm", description=__doc__)
    parser.add_argument("--version", action="version", version=f"satsfm {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("score", help="score WRIVA-CVGL predictions against a site's reference metadata")
    p.add_argument("site_dir", type=Path, help="site folder with reference/*.json")
    p.add_argument("pred_dir", type=Path, help="folder of <stem>.json predictions (or a submission root with <site>/)")
    p.add_argument("--json", type=Path, help="also write the scores, per image, to this JSON file")
    p.add_argument(
        "--heading-convention",
        choices=("true", "scorer"),
        default="true",
        help="headings are true azimuths (default) or include the UTM meridian convergence as the organisers' scorer",
    )
    p.set_defaults(func=_cmd_score)

    p = sub.add_parser("synth", help="write a synthetic site (WRIVA layout, exact ground truth)")
    p.add_argument("scenario", help="campus | two-zones | degraded | sparse | large")
    p.add_argument("--out", type=Path, required=True, help="site folder to write")
    p.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    p.add_argument("--images", type=int, help="number of ground images (default: the scenario's)")
    p.add_argument("--step", type=int, default=0, help="degraded scenario severity 0..4 (default 0)")
    p.add_argument("--loop-fraction", type=float, default=1.0, help="fraction of each walking loop covered")
    p.add_argument("--width", type=int, default=640, help="image width, px")
    p.add_argument("--height", type=int, default=480, help="image height, px")
    p.add_argument("--hfov", type=float, default=70.0, help="horizontal field of view, deg")
    p.add_argument("--half-extent", type=float, default=150.0, help="site half size, m (ortho covers twice this)")
    p.add_argument("--gsd", type=float, default=0.5, help="ortho ground sample distance, m")
    p.add_argument("--ortho-lean", type=float, default=0.0, help="off-nadir lean of the ortho, deg")
    p.add_argument("--cameras", type=int, default=3, help="devices in the collection (default 3; 1: one pinhole)")
    p.add_argument("--exif-strip", type=float, default=0.0, help="fraction of images written without EXIF")
    p.add_argument("--overwrite", action="store_true", help="replace a site already in --out")
    p.add_argument("--heldout", action="store_true", help="allow a held-out seed (9001-9010), to measure on it")
    p.set_defaults(func=_cmd_synth)

    p = sub.add_parser("sfm", help="SfM submodels of a site's ground images (pycolmap), into OUT/sfm/")
    p.add_argument("site_dir", type=Path)
    p.add_argument("--out", type=Path, required=True, help="run folder (results go to OUT/sfm/; reruns resume)")
    p.add_argument("--priors", type=Path, help="JSON {stem: {east_m, north_m, heading_deg}}: spatial "
                   "pairs and geo pruning")  # fmt: skip
    p.add_argument("--neighbors", type=int, default=40, help="retrieval pairs per image (default 40)")
    p.add_argument("--threads", type=int, default=2, help="extraction and matching threads (default 2)")
    p.add_argument("--max-image-size", type=int, default=1600, help="longest side for SIFT, px (default 1600)")
    p.add_argument("--doppelganger", choices=["geo", "none"], default="geo", help="doppelganger pruning")
    p.add_argument("--seed", type=int, default=0)
    _add_calibration_argument(p)
    p.set_defaults(func=_cmd_sfm)

    p = sub.add_parser("crossview", help="cross-view pose hypotheses of every ground image, into OUT/crossview/")
    p.add_argument("site_dir", type=Path)
    p.add_argument("--out", type=Path, required=True, help="run folder (results go to OUT/crossview/)")
    _add_crossview_arguments(p)
    _add_calibration_argument(p)
    p.set_defaults(func=_cmd_crossview)

    p = sub.add_parser("align", help="consensus, alignment with splits and geo-referenced outputs of a run folder")
    p.add_argument("out", type=Path, help="run folder holding sfm/ and crossview/")
    p.add_argument("--outlier-threshold", type=float, default=15.0, help="horizontal outlier threshold, m (15)")
    p.set_defaults(func=_cmd_align)

    p = sub.add_parser("run", help="every stage on a site: cross-view, SfM, consensus and alignment, scores")
    p.add_argument("site_dir", type=Path)
    p.add_argument("--out", type=Path, required=True, help="run folder (reruns resume stage by stage)")
    p.add_argument("--threads", type=int, default=2, help="extraction and matching threads (default 2)")
    p.add_argument(
        "--single-pass",
        action="store_true",
        help="SfM and cross-view once (no second pass pruning doppelgangers by the first's top-1s)",
    )
    p.add_argument("--priors-for-sfm", action="store_true",
                   help="cross-view first, without SfM; its top-1s SfM's priors for pairs and pruning")  # fmt: skip
    _add_crossview_arguments(p)
    _add_calibration_argument(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("demo", help="synthesize the campus scenario, run everything on it, write the report")
    p.add_argument("--out", type=Path, default=Path("satsfm-demo"), help="demo folder (default ./satsfm-demo)")
    p.add_argument("--backend", default="classical", help="cross-view backend: classical (default) | simulated")
    p.add_argument("--images", type=int, default=40, help="ground images (default 40)")
    p.add_argument("--half-extent", type=float, default=150.0, help="site half size, m (default 150)")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("evaluate", help="the paper's tables and error CDFs of a run folder against reference/")
    p.add_argument("out", type=Path, help="run folder (after `satsfm run` or `satsfm align`)")
    p.add_argument("--site", type=Path, required=True, help="the site folder with reference/")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("info", help="describe a site folder: images, reference metadata, satellite rasters")
    p.add_argument("site_dir", type=Path)
    p.set_defaults(func=_cmd_info)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return args.func(args)
    except SatsfmError as exc:
        print(f"satsfm: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
