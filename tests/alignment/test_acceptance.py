"""The alignment stage's acceptance runs on full-size synthetic sites with real SfM (slow)."""

from pathlib import Path

import numpy as np
import pycolmap
import pytest

from satsfm import sfm
from satsfm.alignment.pipeline import run
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.hypotheses import read_hypotheses
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.crossview.simulated import SimulatedConfig
from satsfm.evaluation.cvgl import score_site
from satsfm.evaluation.summaries import evaluate
from satsfm.geo.similarity import fit_similarity
from satsfm.io.site import load_site
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.generate import load_site_record, synthesize_site

pytestmark = pytest.mark.slow
SIMULATED = {"outlier_rate": 0.2, "sigma_m": 3.0, "sigma_deg": 5.0, "topk_recall": 0.5}


def _truth_enu(site_dir: Path, out: Path) -> dict[str, np.ndarray]:
    frame = read_hypotheses(out / "crossview" / "hypotheses.json").frame
    return {stem: frame.enu_from_lla(e.lat_deg, e.lon_deg, e.alt_m)
            for stem, e in load_site(site_dir).reference_extrinsics().items()}  # fmt: skip


def _scores(site: Path, out: Path) -> tuple:
    ours = score_site(site, out / "submission" / site.name)
    baseline = score_site(site, out / "baseline" / "submission" / site.name)
    crossview = score_site(site, out / "crossview" / "submission" / site.name)
    print(f"  median / P90: ours {ours.median_error_m:.2f} / {ours.p90_error_m:.2f} m, baseline "
          f"{baseline.median_error_m:.2f} / {baseline.p90_error_m:.2f} m, cross-view top-1 "
          f"{crossview.median_error_m:.2f} / {crossview.p90_error_m:.2f} m; heading median ours "
          f"{ours.median_heading_error_deg:.2f} deg")  # fmt: skip
    return ours, baseline, crossview


def test_glued_doppelganger_loop_is_split_and_localized(tmp_path):
    """Without pruning COLMAP folds the campus loop onto itself (one model, 23 m median error); the
    consensus aligns one half and the split re-aligns the other."""
    site = synthesize_site(SynthConfig(scenario="campus", n_images=80, seed=0), tmp_path / "synth-campus")
    out = tmp_path / "run"
    sfm.run(site, out, sfm.SfmConfig(doppelganger="none"))
    crossview_run(site, out, CrossviewConfig(backend="simulated", seed=1, simulated=SimulatedConfig(**SIMULATED)))
    poses = run(out)
    parts = {p.part for p in poses.values() if p.part}
    statuses = {s: sum(p.status.startswith(s) for p in poses.values()) for s in ("aligned", "crossview")}
    print(f"\ncampus glued: parts {sorted(parts)}, statuses {statuses}")
    ours, baseline, _ = _scores(site, out)
    assert len(parts) >= 2  # split
    assert ours.median_error_m <= 2.0 and ours.p90_error_m <= baseline.p90_error_m
    ev = evaluate(out, site)
    print(f"  {ev}")
    assert abs(ev["scale"]["aligned"] - 1.0) <= 0.02


def test_two_zones_merge_into_one_metric_model(tmp_path):
    site = synthesize_site(SynthConfig(scenario="two-zones", n_images=120, seed=0), tmp_path / "synth-two-zones")
    out = tmp_path / "run"
    sfm.run(site, out)
    crossview_run(site, out, CrossviewConfig(backend="simulated", seed=1, simulated=SimulatedConfig(**SIMULATED)))
    run(out)
    record, _ = load_site_record(site)
    merged = pycolmap.Reconstruction(out / "aligned" / "model")
    stems = [Path(merged.image(i).name).stem for i in merged.reg_image_ids()]
    zones = {record["images"][s]["zone"] for s in stems}
    truth = _truth_enu(site, out)
    centres = np.array([merged.image(i).projection_center() for i in merged.reg_image_ids()])
    target = np.array([truth[s] for s in stems])
    errors = np.linalg.norm((centres - target)[:, :2], axis=1)
    all_scale = fit_similarity(centres, target).scale
    ev = evaluate(out, site)
    print(f"\ntwo-zones merged: {len(stems)} images from zones {sorted(zones)}, median error "
          f"{np.median(errors):.2f} m, scale {ev['scale']['aligned']:.4f} on its {ev['images']['faildet']} reliable "
          f"inliers ({all_scale:.4f} on every merged camera, flagged outliers included)")  # fmt: skip
    _scores(site, out)
    assert zones == {0, 1}
    assert np.median(errors) <= 2.0 and abs(ev["scale"]["aligned"] - 1.0) <= 0.02
