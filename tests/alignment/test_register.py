"""Images no part placed, registered into the merged ENU model by their verified matches."""

import json
import shutil
from pathlib import Path

import numpy as np
import pycolmap

from satsfm.alignment.pipeline import run
from satsfm.crossview.config import CrossviewConfig, SimulatedConfig
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.evaluation.cvgl import score_site
from satsfm.sfm.submodel import read_submodels


def _leave_out(sfm_dir: Path, name: str) -> None:
    """``name`` as SfM had not registered it: out of submodel 0's model, ``submodel.json`` and the
    summary's counts, into its ``unregistered``."""
    rec = pycolmap.Reconstruction(sfm_dir / "0")
    rec.deregister_frame(rec.find_image_with_name(name).frame_id)
    rec.write(sfm_dir / "0")
    record = json.loads((sfm_dir / "0" / "submodel.json").read_text())
    record["images"] = [im for im in record["images"] if im["name"] != name]
    record["num_images"] = len(record["images"])
    (sfm_dir / "0" / "submodel.json").write_text(json.dumps(record))
    summary = json.loads((sfm_dir / "summary.json").read_text())
    summary["submodels"][0]["num_images"] -= 1
    summary["num_registered"] -= 1
    summary["unregistered"].append(name)
    (sfm_dir / "summary.json").write_text(json.dumps(summary))


def test_an_image_sfm_left_out_lands_by_its_matches_within_a_metre(campus_walk, walk_run, tmp_path):
    """The walk's middle view taken out of its submodel (its matches stay in the database): the
    alignment registers it into the merged model by absolute pose within 1 m of the truth, though its own
    cross-view hypotheses are all 40 m or more off, and the merged model holds it with its inliers."""
    _, out = walk_run
    names = sorted(read_submodels(out)[0].names)
    left_out = names[len(names) // 2]
    stem = Path(left_out).stem
    shutil.copytree(out / "sfm", tmp_path / "sfm")
    _leave_out(tmp_path / "sfm", left_out)
    simulated = SimulatedConfig(outlier_rate=0.0, sigma_m=0.5, sigma_deg=1.0, topk_recall=1.0)
    crossview_run(campus_walk, tmp_path, CrossviewConfig(backend="simulated", seed=3, simulated=simulated))
    hyps_path = tmp_path / "crossview" / "hypotheses.json"
    hyps = json.loads(hyps_path.read_text())
    for h in hyps["images"][stem]["hypotheses"]:  # its own evidence far off: only its matches can place it
        h["east_m"] += 40.0
    hyps_path.write_text(json.dumps(hyps))

    poses = run(tmp_path)
    errors = {s.stem: s.error_m for s in score_site(campus_walk, tmp_path / "submission" / campus_walk.name).per_image}
    alignment = json.loads((tmp_path / "aligned" / "alignment.json").read_text())
    record = alignment["registration"]["registered"][stem]
    print(f"\n{stem}: {poses[stem].status}, {errors[stem]:.2f} m off (its neighbours "
          f"{np.median([e for s, e in errors.items() if s != stem]):.2f} m in the median); {record}")  # fmt: skip
    assert poses[stem].status.startswith("aligned-registered: absolute pose")
    assert errors[stem] <= 1.0
    assert record["num_inliers"] >= 20 and 0.0 < poses[stem].confidence <= 1.0
    merged = pycolmap.Reconstruction(tmp_path / "aligned" / "model")
    image = merged.find_image_with_name(left_out)
    assert image is not None and image.num_points3D == record["num_inliers"]
    assert np.allclose(image.projection_center(), [poses[stem].east_m, poses[stem].north_m, poses[stem].up_m])
