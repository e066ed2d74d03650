"""``satsfm evaluate``: a run folder against the site's reference metadata, as in the paper's tables.

Variants (PIPELINE section 7), every error in the challenge metric's frame:

- ``ours``: each image's top-1 cross-view hypothesis (``OUT/crossview/submission``);
- ``robust``: the consensus-implied pose where the image is in an aligned part (or registered into the
  merged model by its matches: status ``aligned-*``), else its top-1;
- ``faildet``: ``robust`` restricted to images in reliable parts that agree with them (status ``aligned``);
- ``sfm_all``: the aligned SfM pose of every image in an aligned part; ``sfm_valid``: the same on the
  *valid* images, those whose top-1 lies within the run's outlier threshold of their aligned pose (and
  ``satgnd_valid``: the top-1 of those images);
- ``baseline``: the submodels aligned to the top-1s by pycolmap's robust Sim3.

``p90_error_m`` / ``p90_heading_error_deg`` are the WRIVA-CVGL metric of the final submission (all
images, fallbacks included), ``fraction_within_5m`` its share of images within 5 m and
``fraction_within_5m_ours`` the cross-view top-1's. ``scale.aligned`` / ``scale.unaligned``: the scale
of a similarity fitted from the merged ENU model's (its ``faildet`` cameras) / the largest raw SfM
submodel's camera centres to the true ones, robustly (LO-RANSAC, inliers within 5 m of the truth): a
few images placed wrongly, such as four views folded onto a look-alike building 52 m away, are what P90
and the medians count, and would move a least-squares scale by a quarter (demo: 0.764 against 0.995).

Writes ``OUT/eval/summaries.json``, ``per_image.csv``, ``tables.md`` (Tables 2 and 3) and ``cdf.png``.
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap

from satsfm.errors import SatsfmError
from satsfm.evaluation.cvgl import CvglScore, score_predictions
from satsfm.evaluation.figures import pyplot
from satsfm.geo.enu import LocalEnu
from satsfm.geo.similarity import robust_sim3d
from satsfm.io.jsonfile import read_json_object, write_json
from satsfm.io.site import load_site
from satsfm.io.submission import Prediction, read_predictions, status_kind
from satsfm.io.wriva import WrivaExtrinsics

log = logging.getLogger(__name__)

SCALE_INLIER_M = 5.0


def _score(site: str, refs: Mapping[str, WrivaExtrinsics], preds: Mapping[str, Prediction]) -> CvglScore | None:
    refs = {s: r for s, r in refs.items() if s in preds}
    return score_predictions(site, refs, preds) if refs else None


def _median(score: CvglScore | None, heading: bool = False) -> float | None:
    if score is None:
        return None
    return score.median_heading_error_deg if heading else score.median_error_m


def _scale_to_truth(rec: pycolmap.Reconstruction, frame: LocalEnu, refs: Mapping[str, WrivaExtrinsics],
                    stems: set[str] | None = None) -> float | None:  # fmt: skip
    """Scale of the robust similarity from ``rec``'s camera centres (of ``stems``, default all) to the
    true ones (module docstring); None with fewer than 3 cameras or no consensus."""
    pairs = [(rec.image(i).projection_center(), refs[stem]) for i in rec.reg_image_ids()
             if (stem := Path(rec.image(i).name).stem) in refs and (stems is None or stem in stems)]  # fmt: skip
    if len(pairs) < 3:
        return None
    centres = np.array([c for c, _ in pairs])
    truth = np.array([frame.enu_from_lla(r.lat_deg, r.lon_deg, r.alt_m or 0.0) for _, r in pairs])
    truth_from_model = robust_sim3d(centres, truth, SCALE_INLIER_M)
    return None if truth_from_model is None else truth_from_model.scale


def evaluate_if_reference(out_dir: str | Path, site_dir: str | Path) -> dict | None:
    """:func:`evaluate`, when the site has reference metadata to score against; else None."""
    return evaluate(out_dir, site_dir) if load_site(site_dir).reference_paths else None


def evaluate(out_dir: str | Path, site_dir: str | Path) -> dict:
    out_dir = Path(out_dir)
    site = load_site(site_dir)
    refs = site.reference_extrinsics()
    if not refs:
        raise SatsfmError(f"site {site.root} has no reference metadata to evaluate against")
    folders = {"final": out_dir / "submission" / site.name, "top1": out_dir / "crossview" / "submission" / site.name,
               "baseline": out_dir / "baseline" / "submission" / site.name}  # fmt: skip
    for name, folder in folders.items():
        if not folder.is_dir():
            raise SatsfmError(f"{out_dir}: no {name} predictions in {folder}; run `satsfm run` (or align) first")
    final, top1, baseline = (read_predictions(f) for f in folders.values())
    alignment = read_json_object(out_dir / "aligned" / "alignment.json")
    enu = LocalEnu.from_dict(read_json_object(out_dir / "aligned" / "origin.json"))
    valid_threshold_m = alignment["config"]["outlier_threshold_m"]

    aligned = {s: p for s, p in final.items() if status_kind(p.status).startswith("aligned")}
    robust = {s: aligned[s] if s in aligned else top1[s] for s in final if s in aligned or s in top1}
    faildet = {s: p for s, p in final.items() if status_kind(p.status) == "aligned"}
    valid = []
    for stem, pose in aligned.items():
        if stem in top1:
            a = enu.enu_from_lla(pose.lat_deg, pose.lon_deg, 0.0)
            b = enu.enu_from_lla(top1[stem].lat_deg, top1[stem].lon_deg, 0.0)
            if np.linalg.norm(a - b) <= valid_threshold_m:
                valid.append(stem)
    scores = {
        "ours": _score(site.name, refs, top1), "robust": _score(site.name, refs, robust),
        "faildet": _score(site.name, refs, faildet), "sfm_all": _score(site.name, refs, aligned),
        "sfm_valid": _score(site.name, refs, {s: aligned[s] for s in valid}),
        "satgnd_valid": _score(site.name, refs, {s: top1[s] for s in valid}),
        "baseline": _score(site.name, refs, baseline), "final": _score(site.name, refs, final),
    }  # fmt: skip

    sfm_summary = read_json_object(out_dir / "sfm" / "summary.json")
    consensus = read_json_object(out_dir / "consensus" / "summary.json")
    merged = pycolmap.Reconstruction(out_dir / "aligned" / "model")
    largest = sfm_summary["submodels"][0]["path"] if sfm_summary["submodels"] else None
    unaligned = pycolmap.Reconstruction(out_dir / "sfm" / largest) if largest else None
    merged_parts = {p["part"] for p in alignment["parts"] if p["similarity"] is not None and
                    (p["reason"] == "ok" or p["inherited"])}  # fmt: skip

    final_score = scores["final"]
    assert final_score is not None  # every reference image has a final prediction to score
    summary: dict[str, Any] = {
        "site": site.name,
        "simulation": bool(alignment.get("simulation")),
        "median_error_m": {k: _median(scores[k]) for k in ("ours", "robust", "faildet", "sfm_valid", "sfm_all",
                                                           "satgnd_valid")},
        "median_heading_error_deg": {k: _median(scores[k], heading=True) for k in ("ours", "robust", "faildet")},
        "p90_error_m": final_score.p90_error_m,
        "p90_heading_error_deg": final_score.p90_heading_error_deg,
        "fraction_within_5m": final_score.fraction_within_5m,
        "fraction_within_5m_ours": scores["ours"].fraction_within_5m if scores["ours"] else None,
        "images": {"input": len(site.image_paths), "sfm_registered": sfm_summary["num_registered"],
                   "valid_satgnd": len(valid), "submitted": len(final), "faildet": len(faildet)},
        "scale": {"aligned": _scale_to_truth(merged, enu, refs, set(faildet)) if merged.num_reg_images() else None,
                  "unaligned": _scale_to_truth(unaligned, enu, refs) if unaligned is not None else None},
        "submodels": {"sfm": len(sfm_summary["submodels"]), "after_split": len(alignment["parts"]),
                      "merged": len(merged_parts),
                      "unreliable": sum(not c["reliable"] for c in consensus["submodels"])},
        "baseline": {"median_error_m": _median(scores["baseline"]),
                     "p90_error_m": scores["baseline"].p90_error_m if scores["baseline"] else None},
    }  # fmt: skip
    eval_dir = out_dir / "eval"
    write_json(eval_dir / "summaries.json", summary)
    _write_per_image(eval_dir / "per_image.csv", scores, final)
    (eval_dir / "tables.md").write_text(tables_markdown(summary))
    _plot_cdf(eval_dir / "cdf.png", scores)
    medians = summary["median_error_m"]
    log.info("evaluate: P90 %.2f m, median ours %.2f / robust %.2f / faildet %s m, baseline P90 %s m -> %s",
             summary["p90_error_m"], medians["ours"], medians["robust"], fmt(medians["faildet"]),
             fmt(summary["baseline"]["p90_error_m"]), eval_dir)  # fmt: skip
    return summary


def fmt(value: float | None, digits: int = 2) -> str:
    """A figure for a table: ``digits`` decimals, ``n/a`` for none."""
    return "n/a" if value is None else f"{value:.{digits}f}"


TABLE3_HEADER = ("input | SfM registered | valid sat/gnd | sat/gnd (valid) m | aligned SfM (valid) m | "
                 "aligned SfM (all) m | scale aligned | scale unaligned")  # fmt: skip
"""The columns of the paper's Table 3 (``table3_cells``)."""


def table3_cells(s: dict) -> str:
    """One site's Table 3 row (its ``summaries.json``), the cells between the outer bars."""
    m, im = s["median_error_m"], s["images"]
    return (f"{im['input']} | {im['sfm_registered']} | {im['valid_satgnd']} | {fmt(m['satgnd_valid'])} | "
            f"{fmt(m['sfm_valid'])} | {fmt(m['sfm_all'])} | "
            f"{fmt(s['scale']['aligned'], 3)} | {fmt(s['scale']['unaligned'], 3)}")  # fmt: skip


def tables_markdown(s: dict) -> str:
    m, h, im = s["median_error_m"], s["median_heading_error_deg"], s["images"]
    banner = (
        [
            "**SIMULATION**: these hypotheses were drawn from the truth (the `simulated` backend); no figure "
            "here is a localization result.",
            "",
        ]
        if s.get("simulation")
        else []
    )
    lines = [
        f"# {s['site']}", "", *banner,
        "Table 2: median error per image", "",
        "| variant | position (m) | heading (deg) |", "|---|---|---|",
        f"| Ours (top-1 cross-view) | {fmt(m['ours'])} | {fmt(h['ours'])} |",
        f"| +Robust (consensus) | {fmt(m['robust'])} | {fmt(h['robust'])} |",
        f"| +Fail.Det. ({im['faildet']} images) | {fmt(m['faildet'])} | {fmt(h['faildet'])} |", "",
        "Table 3: SfM and alignment", "",
        f"| {TABLE3_HEADER} |", "|---|---|---|---|---|---|---|---|", f"| {table3_cells(s)} |", "",
        f"WRIVA-CVGL metric of the submission ({im['submitted']} images): P90 {fmt(s['p90_error_m'])} m, heading "
        f"P90 {fmt(s['p90_heading_error_deg'])} deg; baseline P90 {fmt(s['baseline']['p90_error_m'])} m, median "
        f"{fmt(s['baseline']['median_error_m'])} m. Submodels: {s['submodels']['sfm']} from SfM, "
        f"{s['submodels']['after_split']} after splits, {s['submodels']['merged']} merged, "
        f"{s['submodels']['unreliable']} unreliable.", "",
    ]  # fmt: skip
    return "\n".join(lines)


def _write_per_image(path: Path, scores: dict[str, CvglScore | None], final: Mapping[str, Prediction]) -> None:
    columns = ["ours", "robust", "faildet", "baseline", "final"]
    errors = {k: {i.stem: i for i in score.per_image} if (score := scores[k]) else {} for k in columns}
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["stem", "status", "confidence"] + [f"{k}_{q}" for k in columns for q in ("m", "deg")])
        for stem in sorted(final):
            row = [stem, final[stem].status, final[stem].confidence]
            for k in columns:
                image_score = errors[k].get(stem)
                row += ["" if image_score is None else image_score.error_m,
                        "" if image_score is None else image_score.heading_error_deg]  # fmt: skip
            writer.writerow(row)


def _plot_cdf(path: Path, scores: dict[str, CvglScore | None]) -> None:
    plt = pyplot()
    if plt is None:
        return
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for key, label in (("ours", "Ours (top-1)"), ("robust", "+Robust"), ("faildet", "+Fail.Det."),
                       ("baseline", "baseline (top-1 Sim3)")):  # fmt: skip
        score = scores[key]
        if score is None:
            continue
        e = np.sort([i.error_m for i in score.per_image if i.error_m is not None])
        ax.step(e, np.arange(1, len(e) + 1) / len(e), where="post", label=f"{label} ({len(e)})")
    ax.set_xscale("log")
    ax.set_xlabel("horizontal error (m)")
    ax.set_ylabel("fraction of images")
    ax.axvline(5.0, color="grey", lw=0.5)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
