"""The ``satsfm`` command line. Errors the user caused print one line and exit with code 2.

Every setting of a stage is a flag generated from its config dataclass (``satsfm.settings``): ``--help``
lists them with their docs and defaults, ``--config FILE`` reads a TOML file of the same shape (what
``--print-config`` prints and every run writes beside its outputs), and flags override the file.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from satsfm import __version__
from satsfm.errors import SatsfmError

log = logging.getLogger("satsfm")

# short spellings of the most used settings, beside their generated flags
RUN_ALIASES = {
    "crossview.backend": ("--backend",),
    "crossview.top_k": ("--top-k",),
    "crossview.seed": ("--seed",),
    "sfm.num_threads": ("--threads",),
    "crossview.learned.weights": ("--weights",),
    "crossview.learned.fine_weights": ("--fine-weights",),
    "crossview.ensemble.calibration": ("--score-calibration",),
    **{f"crossview.simulated.{name}": (f"--sim-{name.replace('_', '-')}",)
       for name in ("outlier_rate", "doppel_rate", "sigma_m", "sigma_deg", "topk_recall")},
}  # fmt: skip
CROSSVIEW_ALIASES = {k.removeprefix("crossview."): v for k, v in RUN_ALIASES.items() if k.startswith("crossview.")}


def _configured(p: argparse.ArgumentParser, cls: type, aliases: Mapping[str, tuple[str, ...]] | None = None,
                prefix: str = "") -> None:  # fmt: skip
    """The flags of config ``cls`` (``prefix`` its place in the command's config), ``--config`` and
    ``--print-config``."""
    from satsfm.settings import add_arguments

    p.add_argument("--config", type=Path, help="TOML file of settings (the shape --print-config prints)")
    p.add_argument("--print-config", action="store_true", help="print the resolved settings as TOML and exit")
    add_arguments(p, cls, prefix, aliases)
    p.set_defaults(config_class=cls)


def _resolved(args: argparse.Namespace) -> Any:
    from satsfm.learned.config import TrainConfig, preset_config
    from satsfm.settings import read_toml, resolve

    base = None
    if args.config_class is TrainConfig:  # a preset's values under the file's and the flags'
        name = getattr(args, "preset", None) or (read_toml(args.config) if args.config else {}).get("preset")
        base = preset_config(name or TrainConfig.preset, args.model_name)
    return resolve(args.config_class, args, args.config, base)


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


def _seed_range(text: str) -> range:
    """``A-B`` (both included) or ``A``."""
    first, _, last = text.partition("-")
    try:
        seeds = range(int(first), int(last or first) + 1)
    except ValueError:
        raise SatsfmError(f"--seeds takes A-B or A, got {text!r}") from None
    if not seeds:
        raise SatsfmError(f"--seeds {text}: the range is empty")
    return seeds


def _cmd_synth(args: argparse.Namespace, conf: Any) -> int:
    from satsfm.synthetic.config import check_seed
    from satsfm.synthetic.generate import synthesize_site

    if args.seeds is None:
        out = synthesize_site(conf, args.out, overwrite=args.overwrite, heldout=args.heldout)
        print(f"synthetic {conf.scenario} site written to {out}")
        return 0
    seeds = _seed_range(args.seeds)
    for seed in seeds:  # all refused before any is written
        check_seed(seed, args.heldout)
    for seed in seeds:  # a collection, e.g. to train on: one site per seed
        out = synthesize_site(dataclasses.replace(conf, seed=seed), args.out / f"{conf.scenario}-{seed}",
                              overwrite=args.overwrite, heldout=args.heldout)  # fmt: skip
        log.info("synth: %s", out)
    print(f"{len(seeds)} synthetic {conf.scenario} sites written to {args.out}/{conf.scenario}-<seed>")
    return 0


def _cmd_train(args: argparse.Namespace, conf: Any) -> int:
    from satsfm.learned.backend import require_torch

    require_torch()
    from satsfm.learned.train import train

    if not args.sites:
        raise SatsfmError(f"satsfm train {args.model_name} needs --sites DIR [DIR ...] (posed sites: reference/ as "
                          "labels)")  # fmt: skip
    sites = [site for d in args.sites for site in _site_folders(d)]
    weights = train(args.model_name, sites, args.out, conf, resume=args.resume)
    what = "retriever" if args.model_name == "retrieval" else "fine matcher"
    print(f"{what} trained on {len(sites)} sites: {weights}")
    return 0


def _cmd_calibrate(args: argparse.Namespace, conf: Any) -> int:
    from satsfm.learned.backend import require_torch

    require_torch()
    from satsfm.learned.calibrate import calibrate

    if not args.sites:
        raise SatsfmError("satsfm calibrate needs --sites DIR [DIR ...] (posed sites: reference/ as labels)")
    sites = [site for d in args.sites for site in _site_folders(d)]
    path = calibrate(sites, args.out, conf, args.workers)
    print(f"scores of the ensemble's backends calibrated on {len(sites)} sites: {path}")
    return 0


def _site_folders(path: Path) -> list[Path]:
    """A site folder, or a folder of site folders (``satsfm synth --seeds``)."""
    if not path.is_dir():
        raise SatsfmError(f"site folder {path} not found")
    if (path / "ground").is_dir() or (path / "maxar").is_dir():
        return [path]
    children = sorted(c for c in path.iterdir() if c.is_dir())
    if not children:
        raise SatsfmError(f"{path} holds no site folder")
    return children


def _cmd_sfm(args: argparse.Namespace, conf: Any) -> int:
    from satsfm import sfm
    from satsfm.sfm.pipeline import read_priors

    priors = read_priors(args.priors) if args.priors else None
    result = sfm.run(args.site_dir, args.out, conf, priors=priors, calibration=args.calibration)
    sizes = ", ".join(str(len(s.images)) for s in result.submodels) or "none"
    print(f"{result.summary['num_registered']}/{result.summary['num_images']} images registered in "
          f"{len(result.submodels)} submodel(s) ({sizes}); results in {result.out_dir}")  # fmt: skip
    return 0


def _cmd_crossview(args: argparse.Namespace, conf: Any) -> int:
    from satsfm.crossview.pipeline import default_executor, run
    from satsfm.sfm.submodel import read_submodels

    submodels = read_submodels(args.out) if (Path(args.out) / "sfm" / "summary.json").exists() else []
    executor = default_executor(conf, args.workers)
    hyps = run(args.site_dir, args.out, conf, submodels=submodels, calibration=args.calibration, executor=executor)
    label = " (SIMULATED from reference/)" if hyps.simulation else ""
    registered = {Path(im.name).stem for sub in submodels for im in sub.images} & set(hyps.images)
    each = f"top-{conf.top_k} hypotheses each" if conf.satellite_backend else "one per image with a GPS fix"
    print(f"{len(hyps.images)} images localized by {conf.backend}{label}, {each} "
          f"({len(registered)} registered in {Path(args.out) / 'sfm'}: cameras, pitch, roll and ground from there); "
          f"results in {Path(args.out) / 'crossview'}")  # fmt: skip
    return 0


def _cmd_align(args: argparse.Namespace, conf: Any) -> int:
    from satsfm.alignment.pipeline import run

    poses = run(args.out, conf)
    aligned = sum(p.status == "aligned" for p in poses.values())
    print(f"{len(poses)} images geo-localized ({aligned} aligned through SfM); submission in "
          f"{Path(args.out) / 'submission'}")  # fmt: skip
    return 0


def _cmd_run(args: argparse.Namespace, conf: Any) -> int:
    from satsfm.run import run

    summary = run(args.site_dir, args.out, conf)
    if "eval" in summary:
        print((Path(args.out) / "eval" / "tables.md").read_text())
    print(f"results in {args.out} (submission: {Path(args.out) / 'submission'})")
    return 0


def _cmd_batch(args: argparse.Namespace, conf: Any) -> int:
    from satsfm.batch import batch

    if not args.site_dirs:
        raise SatsfmError("satsfm batch needs one or more SITE folders")
    board = batch(args.site_dirs, args.out, conf)
    print((Path(args.out) / "leaderboard.md").read_text())
    failed = [name for name, e in board["sites"].items() if e["error"] is not None]
    print(f"results in {args.out} (leaderboard.json, index.html){'; failed: ' + ', '.join(failed) if failed else ''}")
    return 0


def _cmd_demo(args: argparse.Namespace, conf: Any) -> int:
    from satsfm.run import demo

    report = demo(args.out, conf)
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


def _subcommand(sub, name: str, help_text: str, func: Callable) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help_text, description=help_text)
    p.set_defaults(func=func)
    return p


def build_parser() -> argparse.ArgumentParser:
    from satsfm.alignment.split import AlignConfig
    from satsfm.config import BatchConfig, DemoConfig, RunConfig
    from satsfm.crossview.config import CrossviewConfig
    from satsfm.learned.config import MODELS, TrainConfig
    from satsfm.sfm.config import SfmConfig
    from satsfm.synthetic.config import SynthConfig

    parser = _Parser(prog="satsfm", description=__doc__.split("\n")[0])
    parser.add_argument("--version", action="version", version=f"satsfm {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    configured: list[tuple[argparse.ArgumentParser, type, dict]] = []  # their config flags go last

    p = _subcommand(sub, "run", "every stage on a site: SfM, cross-view, again pruned, alignment, scores", _cmd_run)
    configured.append((p, RunConfig, RUN_ALIASES))
    p.add_argument("site_dir", type=Path, nargs="?", help="the site folder (WRIVA-CVGL layout)")
    p.add_argument("--out", type=Path, help="run folder (reruns resume stage by stage)")
    p.add_argument("--single-pass", dest="resolve_doppelgangers", action="store_false", default=argparse.SUPPRESS,
                   help="SfM and cross-view once (the same as --no-resolve-doppelgangers)")  # fmt: skip

    p = _subcommand(sub, "batch", "many sites through `satsfm run` (locally or on Ray) and their leaderboard",
                    _cmd_batch)  # fmt: skip
    configured.append((p, BatchConfig, {f"run.{k}": v for k, v in RUN_ALIASES.items()}))
    p.add_argument("site_dirs", type=Path, nargs="*", metavar="SITE", help="site folders (WRIVA-CVGL layout)")
    p.add_argument("--out", type=Path, help="batch folder: OUT/<site>/ per site, the leaderboard beside them")

    p = _subcommand(sub, "demo", "synthesize the campus scenario, run everything on it, write the report", _cmd_demo)
    models = ("crossview.backend", "crossview.learned.weights", "crossview.learned.fine_weights",
              "crossview.ensemble.calibration")  # fmt: skip
    configured.append((p, DemoConfig, {**{f"run.{k}": RUN_ALIASES[k] for k in models},
                                       "half_extent_m": ("--half-extent",)}))  # fmt: skip
    p.add_argument("--out", type=Path, default=Path("satsfm-demo"), help="demo folder (default ./satsfm-demo)")

    p = _subcommand(sub, "sfm", "SfM submodels of a site's ground images (pycolmap), into OUT/sfm/", _cmd_sfm)
    configured.append((p, SfmConfig, {"num_threads": ("--threads",)}))
    p.add_argument("site_dir", type=Path, nargs="?", help="the site folder (WRIVA-CVGL layout)")
    p.add_argument("--out", type=Path, help="run folder (results go to OUT/sfm/; reruns resume)")
    p.add_argument("--priors", type=Path, help="JSON {stem: {east_m, north_m, heading_deg}}: spatial pairs and "
                   "geo pruning")  # fmt: skip
    p.add_argument("--calibration", type=Path, help="JSON of known intrinsics per image or camera, used as given")

    p = _subcommand(sub, "crossview", "cross-view pose hypotheses of every ground image, into OUT/crossview/",
                    _cmd_crossview)  # fmt: skip
    configured.append((p, CrossviewConfig, CROSSVIEW_ALIASES))
    p.add_argument("site_dir", type=Path, nargs="?", help="the site folder (WRIVA-CVGL layout)")
    p.add_argument("--out", type=Path, help="run folder (results go to OUT/crossview/)")
    p.add_argument("--calibration", type=Path, help="JSON of known intrinsics per image or camera, used as given")
    p.add_argument("--workers", type=int, default=RunConfig.workers,
                   help="processes the images run in: 0 one per CPU, 1 this process alone")  # fmt: skip

    p = _subcommand(sub, "align", "consensus, alignment with splits and geo-referenced outputs of a run folder",
                    _cmd_align)  # fmt: skip
    configured.append((p, AlignConfig, {}))
    p.add_argument("out", type=Path, nargs="?", help="run folder holding sfm/ and crossview/")

    p = _subcommand(sub, "synth", "write a synthetic site (WRIVA layout, exact ground truth)", _cmd_synth)
    configured.append((p, SynthConfig, {"n_images": ("--images",), "degraded_step": ("--step",),
                                        "exif_strip_fraction": ("--exif-strip",)}))  # fmt: skip
    p.add_argument("scenario_arg", nargs="?", metavar="SCENARIO",
                   help="campus | two-zones | degraded | sparse | large (sets --scenario)")  # fmt: skip
    p.add_argument("--out", type=Path, help="site folder to write")
    p.add_argument("--overwrite", action="store_true", help="replace a site already in --out")
    p.add_argument("--heldout", action="store_true", help="allow a held-out seed (9001-9010), to measure on it")
    p.add_argument("--seeds", help="A-B: one site per seed into OUT/<scenario>-<seed>/ (a training collection)")

    p = _subcommand(sub, "train", "train a learned cross-view model on posed sites (their reference/ the labels)",
                    _cmd_train)  # fmt: skip
    configured.append((p, TrainConfig, {"model.backbone_weights": ("--backbone-weights",)}))
    p.add_argument("model_name", choices=MODELS, help="which model: retrieval (the dense retriever) or fine (the "
                   "fine 3-DoF matcher)")  # fmt: skip
    p.add_argument("--sites", type=Path, nargs="+", metavar="DIR", help="posed sites, or folders of them")
    p.add_argument("--out", type=Path, help="training run folder (weights, config, metrics, curves)")
    p.add_argument("--resume", action="store_true", help="go on from the run folder's last finished epoch")

    p = _subcommand(sub, "calibrate", "calibrate the ensemble's backends' scores on posed sites (reference/ the "
                    "labels): --score-calibration of --backend ensemble", _cmd_calibrate)  # fmt: skip
    configured.append((p, CrossviewConfig, CROSSVIEW_ALIASES))
    p.add_argument("--sites", type=Path, nargs="+", metavar="DIR", help="posed sites, or folders of them (not the "
                   "models' training sites)")  # fmt: skip
    p.add_argument("--out", type=Path, help="calibration folder (calibration.json, labels, each site's hypotheses)")
    p.add_argument("--workers", type=int, default=RunConfig.workers,
                   help="processes the classical matcher's images run in: 0 one per CPU, 1 this one")  # fmt: skip

    p = _subcommand(sub, "evaluate", "the paper's tables and error CDFs of a run folder against reference/",
                    _cmd_evaluate)  # fmt: skip
    p.add_argument("out", type=Path, help="run folder (after `satsfm run` or `satsfm align`)")
    p.add_argument("--site", type=Path, required=True, help="the site folder with reference/")

    p = _subcommand(sub, "score", "score WRIVA-CVGL predictions against a site's reference metadata", _cmd_score)
    p.add_argument("site_dir", type=Path, help="site folder with reference/*.json")
    p.add_argument("pred_dir", type=Path, help="folder of <stem>.json predictions (or a submission root with <site>/)")
    p.add_argument("--json", type=Path, help="also write the scores, per image, to this JSON file")
    p.add_argument("--heading-convention", choices=("true", "scorer"), default="true",
                   help="headings are true azimuths (default) or include the UTM meridian convergence as the "
                   "organisers' scorer")  # fmt: skip

    p = _subcommand(sub, "info", "describe a site folder: images, reference metadata, satellite rasters", _cmd_info)
    p.add_argument("site_dir", type=Path)

    for p, cls, aliases in configured:
        _configured(p, cls, aliases)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        logging.basicConfig(
            level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
        )
        if getattr(args, "config_class", None) is None:
            return args.func(args)
        conf = _resolved(args)
        if getattr(args, "scenario_arg", None) is not None:  # synth's positional SCENARIO
            conf = dataclasses.replace(conf, scenario=args.scenario_arg)
        if args.print_config:
            from satsfm.settings import to_toml

            print(to_toml(conf), end="")
            return 0
        missing = [name for name in ("site_dir", "out") if name in vars(args) and vars(args)[name] is None]
        if missing:
            names = " and ".join("--out" if n == "out" and args.command != "align" else n.upper() for n in missing)
            raise SatsfmError(f"satsfm {args.command} needs {names}")
        return args.func(args, conf)
    except SatsfmError as exc:
        print(f"satsfm: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
