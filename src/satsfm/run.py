"""``satsfm run``: every stage in order on one site, resumable stage by stage.

SfM submodels, then cross-view hypotheses with each registered image's pitch and roll from its
submodel's gravity (or, with ``priors_for_sfm``, cross-view first, searching pitch, and its hypotheses
handed to SfM as pose priors: spatial pairs and geo pruning of doppelganger edges), consensus and
alignment, then, when the site has reference
metadata, the evaluation (``satsfm.evaluation.summaries``: the paper's variants, tables and plots).
The resolved settings go to ``OUT/config.json``; each stage skips what it already finished; the last
step writes ``OUT/report.html``. ``demo`` does all of it on a synthetic ``campus`` site.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

from satsfm.alignment.pipeline import run as align_run
from satsfm.alignment.split import AlignConfig
from satsfm.crossview.hypotheses import HypothesisSet
from satsfm.crossview.pipeline import CrossviewConfig
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.evaluation.report import write_report
from satsfm.evaluation.summaries import evaluate
from satsfm.io.jsonfile import write_json
from satsfm.io.site import load_site
from satsfm.sfm import SfmConfig
from satsfm.sfm import run as sfm_run
from satsfm.sfm.pairs import PosePrior
from satsfm.timing import timed

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunConfig:
    crossview: CrossviewConfig = field(default_factory=CrossviewConfig)
    sfm: SfmConfig = field(default_factory=SfmConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    priors_for_sfm: bool = False
    """Hand the cross-view top-1s to SfM as pose priors (spatial pairs, geo pruning). Off by default:
    a wrong prior prunes true edges, so this pays only when the cross-view confidences mean something."""


def priors_from_hypotheses(hyps: HypothesisSet) -> dict[str, PosePrior]:
    return {stem: PosePrior(im.top.east_m, im.top.north_m, im.top.heading_deg, im.confidence)
            for stem, im in hyps.images.items() if im.top is not None}  # fmt: skip


def run(site_dir: str | Path, out_dir: str | Path, conf: RunConfig | None = None) -> dict:
    """Run everything; returns the stage timings and, with reference metadata, the scores."""
    conf = conf or RunConfig()
    site = load_site(site_dir, require_rasters=True)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "config.json", {"site": str(site.root.resolve()), **asdict(conf)})
    timings: dict[str, float] = {}

    if conf.priors_for_sfm:
        with timed(timings, "crossview"):
            hyps = crossview_run(site.root, out_dir, conf.crossview)
        with timed(timings, "sfm"):
            sfm_run(site.root, out_dir, conf.sfm, priors=priors_from_hypotheses(hyps))
    else:
        with timed(timings, "sfm"):
            sfm = sfm_run(site.root, out_dir, conf.sfm)
        with timed(timings, "crossview"):
            crossview_run(site.root, out_dir, conf.crossview, submodels=sfm.submodels)
    with timed(timings, "align"):
        align_run(out_dir, conf.align)
    summary: dict = {"timings_s": {k: round(v, 1) for k, v in timings.items()}}
    if site.reference_paths:
        summary["eval"] = evaluate(out_dir, site.root)
    write_json(out_dir / "summary.json", summary)
    report = write_report(out_dir, site.root)
    log.info("run: done in %.0f s; submission in %s, report %s", sum(timings.values()),
             out_dir / "submission" / site.name, report)  # fmt: skip
    return summary


def demo(
    out_dir: str | Path, *, backend: str = "classical", n_images: int = 40, half_extent_m: float = 150.0, seed: int = 0
) -> Path:
    """Synthesize the ``campus`` scenario into ``out_dir/site`` (reused when it is already there) and run
    everything on it into ``out_dir/run``; returns the report's path."""
    from satsfm.synthetic.config import SynthConfig
    from satsfm.synthetic.generate import load_site_record, synthesize_site

    out_dir = Path(out_dir)
    synth = SynthConfig(scenario="campus", n_images=n_images, loop_fraction=0.5, half_extent_m=half_extent_m,
                        seed=seed).validated()  # fmt: skip
    site_dir = out_dir / "site"
    if not (site_dir / "site.json").exists() or load_site_record(site_dir)[1] != synth:
        synthesize_site(synth, site_dir, overwrite=True)
    run(site_dir, out_dir / "run", RunConfig(crossview=CrossviewConfig(backend=backend, seed=seed)))
    return out_dir / "run" / "report.html"
