"""``satsfm run``: every stage in order on one site, resumable stage by stage.

SfM submodels, then cross-view hypotheses with each registered image's pitch and roll from its
submodel's gravity, both into ``OUT/first/``; their top-1s go back to SfM as pose priors that prune
doppelganger edges (``satsfm.sfm.doppelganger``) and it maps again into ``OUT/sfm/`` from the same
matches (or copies the first pass's models where the priors cut the pairs it cut); the cross-view stage
runs again on those submodels into ``OUT/crossview/`` (copied from the first when pruning changed none of
its inputs). Both passes are aligned (consensus and alignment) and
the one whose placements more cross-view evidence backs (``alignment_support``) is kept: when it is the
first, its outputs are copied into ``OUT/`` and the second pass's move to ``OUT/second/``; the choice is
written to ``OUT/passes.json``. With ``measured_heights``, the kept pass's cross-view stage then runs
again with each camera its alignment placed reliably at the height above the ground its SfM model and
that alignment's scale measure (``satsfm.alignment.heights.measured_heights_m``; the matcher's
ground-plane view otherwise takes every camera at one prior height, and a camera held lower than that
lands behind where it stood), and is aligned again; that is kept when its placements are backed at
least as well (``alignment_support``), the other in ``OUT/unmeasured/`` (or ``OUT/measured/``).
A single pass, or a rerun that finds the choice made, aligns ``OUT/``;
a rerun with other settings first moves ``OUT/second/`` back, so that both passes resume stage by stage.
Then, when the site has reference metadata, the evaluation (``satsfm.evaluation.summaries``: the
paper's variants, tables and plots). With ``resolve_doppelgangers`` off (or SfM's ``doppelganger``
"none", or the ``gps`` backend alone: its fixes have no heading to prune by) a single pass runs
straight into ``OUT/``; with
``priors_for_sfm`` the cross-view stage runs first, without SfM, and its hypotheses are SfM's priors for
pairs and pruning.
The resolved settings go to ``OUT/config.toml`` (what ``--config`` reads); each stage skips what it
already finished; the last step writes ``OUT/report.html``. ``demo`` does all of it on a synthetic ``campus`` site.
"""

from __future__ import annotations

import hashlib
import logging
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from satsfm.alignment.pipeline import run as align_run
from satsfm.alignment.poses import ImagePose
from satsfm.config import DemoConfig, RunConfig
from satsfm.crossview.backends import runs_classical
from satsfm.crossview.hypotheses import FALLBACK_BACKEND, HypothesisSet
from satsfm.crossview.pipeline import default_executor
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.evaluation.report import write_report
from satsfm.evaluation.summaries import evaluate_if_reference
from satsfm.executor import Executor
from satsfm.io.jsonfile import read_json_object, write_json
from satsfm.io.site import load_site
from satsfm.settings import to_toml
from satsfm.sfm import run as sfm_run
from satsfm.sfm.pairs import PosePrior
from satsfm.sfm.submodel import read_submodels
from satsfm.timing import timed

log = logging.getLogger(__name__)


def priors_from_hypotheses(hyps: HypothesisSet, reach_m: float, sigma_reach: float) -> dict[str, PosePrior]:
    """Each image's SfM pose prior: its cross-view top-1, or, where it has a position-only fix (``gps``),
    the best-ranked headed hypothesis within reach of the fix (``max(reach_m, sigma_reach * sigma)``)
    when the top-1 is not; none for an image without a headed hypothesis."""
    priors = {}
    for stem, im in hyps.images.items():
        headed = [h for h in im.hypotheses if h.heading_deg is not None and h.backend != FALLBACK_BACKEND]
        if not headed:
            continue
        best = headed[0]
        for fix in (h for h in im.hypotheses if h.heading_deg is None and h.backend != FALLBACK_BACKEND):
            reach = max(reach_m, sigma_reach * fix.sigma_m)
            near = [h for h in headed if np.hypot(h.east_m - fix.east_m, h.north_m - fix.north_m) <= reach]
            best = near[0] if near else best
        assert best.heading_deg is not None
        priors[stem] = PosePrior(best.east_m, best.north_m, best.heading_deg)
    return priors


PASS_OUTPUTS = ("sfm", "crossview", "consensus", "aligned", "submission", "export", "baseline")
"""What one pass of ``run`` writes into its folder, up to the alignment."""
HEIGHT_OUTPUTS = tuple(name for name in PASS_OUTPUTS if name != "sfm")
"""What the measured heights change of a pass (its SfM models stay)."""


def alignment_support(poses: dict[str, ImagePose]) -> float:
    """How much cross-view evidence backs an alignment: the sum of the confidences of the images placed
    where one of their own hypotheses agrees (status ``aligned``; a part's confidence is about the
    fraction of its images backed there)."""
    return float(sum(p.confidence for p in poses.values() if p.status == "aligned"))


def _keep_first_pass(out_dir: Path, first: Path) -> None:
    """Move the second pass's outputs to ``OUT/second/`` and copy the first pass's (``PASS_OUTPUTS``,
    its alignment included) into ``OUT/``."""
    second = out_dir / "second"
    second.mkdir()
    for name in PASS_OUTPUTS:
        if (out_dir / name).exists():
            shutil.move(out_dir / name, second / name)
    for name in PASS_OUTPUTS:
        shutil.copytree(first / name, out_dir / name)


def _with_measured_heights(site_root: Path, out_dir: Path, conf: RunConfig, executor: Executor | None,
                           support: float) -> dict:  # fmt: skip
    """The cross-view stage of ``OUT/`` again with the heights its alignment measured, aligned again, and
    kept when its ``alignment_support`` is at least ``support`` (``OUT/``'s before); the outputs not kept go
    to ``OUT/unmeasured/`` or ``OUT/measured/``. Returns what ``passes.json`` records of it."""
    heights = read_json_object(out_dir / "aligned" / "alignment.json").get("camera_heights_m", {})
    if not heights:
        return {"images": 0, "kept": False}
    unmeasured = out_dir / "unmeasured"
    for name in HEIGHT_OUTPUTS:
        shutil.copytree(out_dir / name, unmeasured / name)
    crossview_run(site_root, out_dir, conf.crossview, submodels=read_submodels(out_dir), calibration=conf.calibration,
                  executor=executor, heights_m=heights)  # fmt: skip
    measured = alignment_support(align_run(out_dir, conf.align))
    kept = measured >= support
    if not kept:
        (out_dir / "measured").mkdir()
        for name in HEIGHT_OUTPUTS:
            shutil.move(out_dir / name, out_dir / "measured" / name)
            shutil.move(unmeasured / name, out_dir / name)
        shutil.rmtree(unmeasured)
    log.info("run: %s the cross-view stage with %d measured camera heights (support %.1f, without them %.1f)",
             "kept" if kept else "dropped", len(heights), measured, support)  # fmt: skip
    return {"images": len(heights), "kept": kept, "support": measured}


def _restore_second_pass(out_dir: Path) -> None:
    """Undo ``_keep_first_pass``: the first pass's copies in ``OUT/`` dropped, ``OUT/second/``'s outputs moved
    back, so that the second pass resumes from what it finished (nothing to undo without ``OUT/second/``)."""
    second = out_dir / "second"
    if not second.is_dir():
        return
    for name in PASS_OUTPUTS:
        shutil.rmtree(out_dir / name, ignore_errors=True)
        if (second / name).exists():
            shutil.move(second / name, out_dir / name)
    shutil.rmtree(second)


def run(site_dir: str | Path, out_dir: str | Path, conf: RunConfig | None = None,
        executor: Executor | None = None) -> dict:  # fmt: skip
    """Run everything; returns the stage timings and, with reference metadata, the scores. ``executor``:
    where the cross-view stage's images run (``satsfm.executor``; by default ``conf.workers`` processes of
    this machine for a backend that gains from them, else this process: ``crossview.pipeline.default_executor``)."""
    conf = conf or RunConfig()
    site = load_site(site_dir, require_rasters=conf.crossview.validated().satellite_backend is not None)
    executor = executor or default_executor(conf.crossview, conf.workers)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    settings = to_toml(conf)
    (out_dir / "config.toml").write_text(f"# satsfm run {site.root.resolve()}\n" + settings)
    reach = (conf.align.outlier_threshold_m, conf.align.consensus.sigma_reach)
    timings: dict[str, float] = {}
    passes: dict | None = None  # which of two passes OUT/ holds
    aligned = False  # OUT/ aligned by the choice of pass

    if conf.priors_for_sfm:
        with timed(timings, "crossview"):
            hyps = crossview_run(site.root, out_dir, conf.crossview, calibration=conf.calibration, executor=executor)
        with timed(timings, "sfm"):
            sfm_run(
                site.root, out_dir, conf.sfm, priors=priors_from_hypotheses(hyps, *reach), calibration=conf.calibration
            )
    else:
        # the second pass prunes by the first's headings: none without a cross-view backend
        two_passes = conf.resolve_doppelgangers and conf.sfm.doppelganger != "none" \
            and conf.crossview.satellite_backend is not None  # fmt: skip
        first, prefix = (out_dir / "first", "first_") if two_passes else (out_dir, "")
        with timed(timings, prefix + "sfm"):
            sfm = sfm_run(site.root, first, conf.sfm, calibration=conf.calibration)
        with timed(timings, prefix + "crossview"):
            hyps = crossview_run(site.root, first, conf.crossview, submodels=sfm.submodels,
                                 calibration=conf.calibration, executor=executor)  # fmt: skip
        if two_passes:
            passes_path = out_dir / "passes.json"
            # the choice stands while the settings (but where the images ran) and the first pass's hypotheses do
            deciding = to_toml(replace(conf, workers=RunConfig.workers)).encode()
            key = hashlib.sha1(deciding + (first / "crossview" / "hypotheses.json").read_bytes()).hexdigest()
            passes = read_json_object(passes_path) if passes_path.exists() else {}
            if passes.get("key") != key:
                _restore_second_pass(out_dir)  # a first pass kept before: the second resumes, not redone
                with timed(timings, "sfm"):
                    priors = priors_from_hypotheses(hyps, *reach)
                    sfm = sfm_run(site.root, out_dir, conf.sfm, priors=priors, pairs_from_priors=False,
                                  matches_from=first, calibration=conf.calibration)  # fmt: skip
                with timed(timings, "crossview"):
                    crossview_run(site.root, out_dir, conf.crossview, submodels=sfm.submodels, reuse_from=first,
                                  calibration=conf.calibration, executor=executor)  # fmt: skip
                with timed(timings, "first_align"):
                    support = {"first": alignment_support(align_run(first, conf.align))}
                with timed(timings, "align"):
                    support["second"] = alignment_support(align_run(out_dir, conf.align))
                kept, other = ("first", "second") if support["first"] > support["second"] else ("second", "first")
                if kept == "first":
                    _keep_first_pass(out_dir, first)
                log.info("run: kept the %s pass (support %.1f, the %s's %.1f)", kept, support[kept], other,
                         support[other])  # fmt: skip
                passes = {"kept": kept, "support": support, "key": key}
                for name in ("unmeasured", "measured"):  # an earlier choice's
                    shutil.rmtree(out_dir / name, ignore_errors=True)
                if conf.measured_heights and runs_classical(conf.crossview):
                    with timed(timings, "heights"):
                        passes["heights"] = _with_measured_heights(site.root, out_dir, conf, executor, support[kept])
                write_json(passes_path, passes)
                aligned = True
    if not aligned:
        with timed(timings, "align"):
            align_run(out_dir, conf.align)
    summary: dict = {"timings_s": {k: round(v, 1) for k, v in timings.items()}}
    if passes is not None:
        summary["passes"] = {k: v for k, v in passes.items() if k != "key"}
    if (scores := evaluate_if_reference(out_dir, site.root)) is not None:
        summary["eval"] = scores
    write_json(out_dir / "summary.json", summary)
    report = write_report(out_dir, site.root)
    log.info("run: done in %.0f s; submission in %s, report %s", sum(timings.values()),
             out_dir / "submission" / site.name, report)  # fmt: skip
    return summary


def demo(out_dir: str | Path, conf: DemoConfig | None = None) -> Path:
    """Synthesize the ``campus`` scenario into ``out_dir/site`` (reused when it is already there) and run
    everything on it into ``out_dir/run``; returns the report's path."""
    from satsfm.synthetic.config import SynthConfig
    from satsfm.synthetic.generate import ensure_site

    conf = conf or DemoConfig()
    out_dir = Path(out_dir)
    synth = SynthConfig(scenario="campus", n_images=conf.images, loop_fraction=0.5, half_extent_m=conf.half_extent_m,
                        seed=conf.seed)  # fmt: skip
    site_dir = ensure_site(synth, out_dir / "site")
    run(site_dir, out_dir / "run", conf.run)
    return out_dir / "run" / "report.html"
