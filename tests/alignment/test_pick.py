"""An image nothing placed takes the hypothesis its rank and the site's placed cameras back most."""

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from satsfm.alignment.pick import PickConfig, pick_hypothesis
from satsfm.alignment.pipeline import run
from satsfm.alignment.split import AlignConfig
from satsfm.consensus.kde import Hypotheses
from satsfm.crossview.config import CrossviewConfig, SimulatedConfig
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.evaluation.cvgl import score_site
from satsfm.sfm.submodel import read_submodels

from .test_register import _leave_out

ON = PickConfig(enabled=True)


def _one_image(east_north_m: list[tuple[float, float]]) -> Hypotheses:
    en = np.array([east_north_m], float)
    return Hypotheses(en, np.zeros(en.shape[:2]))


def test_a_lower_rank_among_placed_cameras_beats_a_top_1_where_nobody_stood():
    placed = np.array([[50.0 + dx, 20.0] for dx in (-4.0, -2.0, 0.0, 2.0, 4.0)])  # a walk along y = 20
    hyps = _one_image([(-120.0, 80.0), (51.0, 21.0), (200.0, -30.0)])
    pick = pick_hypothesis(hyps, placed, 0.8, ON)
    near = sum(np.exp(-np.sum((placed - [51.0, 21.0]) ** 2, axis=1) / 200.0))
    backing = np.array([0.3, 0.8 * (0.3 + near), 0.64 * 0.3])
    assert pick.index == 1
    assert pick.placed_near == pytest.approx(near)
    assert pick.share == pytest.approx(backing[1] / backing.sum())
    # nobody placed, or the pick off: the rank decides
    assert pick_hypothesis(hyps, np.empty((0, 2)), 0.8, ON).index == 0
    assert pick_hypothesis(hyps, placed, 0.8, PickConfig(enabled=False)).index == 0


def test_a_stand_in_is_never_taken_and_one_camera_does_not_overturn_a_far_better_rank():
    placed = np.array([[0.0, 0.0]])
    hyps = _one_image([(np.nan, np.nan), (300.0, 0.0)])  # a backend's stand-in first: no real position
    assert pick_hypothesis(hyps, placed, 0.8, ON).index == 1
    assert pick_hypothesis(_one_image([(np.nan, np.nan)]), placed, 0.8, ON).index == 0
    far_ranks = Hypotheses(np.array([[(300.0, 0.0), (0.0, 20.0)]]), np.zeros((1, 2)), rank=np.array([[0, 9]]))
    assert pick_hypothesis(far_ranks, placed, 0.8, ON).index == 0  # 0.8**9 * (0.3 + 0.14) < 0.3


def test_an_image_with_nothing_shared_takes_its_hypothesis_among_its_neighbours(campus_walk, walk_run, tmp_path):
    """The walk's middle view taken out of its submodel and not registered: its top-1 put 60 m off, where
    no view stands, and its true hypothesis second; it takes the second, within 1 m of its truth, and
    says so; with the pick off it stays at its top-1."""
    _, out = walk_run
    names = sorted(read_submodels(out)[0].names)
    stem = Path(names[len(names) // 2]).stem
    shutil.copytree(out / "sfm", tmp_path / "sfm")
    _leave_out(tmp_path / "sfm", names[len(names) // 2])
    simulated = SimulatedConfig(outlier_rate=0.0, sigma_m=0.5, sigma_deg=1.0, topk_recall=1.0)
    crossview_run(campus_walk, tmp_path, CrossviewConfig(backend="simulated", seed=3, simulated=simulated))
    hyps_path = tmp_path / "crossview" / "hypotheses.json"
    hyps = json.loads(hyps_path.read_text())
    mine = hyps["images"][stem]["hypotheses"]
    mine.insert(0, dict(mine[0], east_m=mine[0]["east_m"] + 60.0))
    hyps_path.write_text(json.dumps(hyps))

    errors = {}
    for enabled in (True, False):
        conf = AlignConfig(register=replace(AlignConfig().register, enabled=False), pick=PickConfig(enabled=enabled))
        poses = run(tmp_path, conf)
        scores = score_site(campus_walk, tmp_path / "submission" / campus_walk.name).per_image
        errors[enabled] = next(s.error_m for s in scores if s.stem == stem)
        if enabled:
            status, record = poses[stem].status, json.loads((tmp_path / "aligned" / "alignment.json").read_text())
    print(f"\n{stem}: {status}; {errors[True]:.2f} m off, {errors[False]:.2f} m with the pick off")
    assert status.startswith("crossview-fallback: not registered by SfM; its hypothesis 2 of")
    assert record["fallbacks"]["images"][stem]["hypothesis"] == 1
    assert errors[True] <= 1.0 and errors[False] >= 55.0


def _split_off(sfm_dir: Path, names: list[str]) -> None:
    """``names`` as SfM had mapped them into a submodel 1 of their own, out of submodel 0."""
    whole = pycolmap.Reconstruction(sfm_dir / "0")
    record = json.loads((sfm_dir / "0" / "submodel.json").read_text())
    summary = json.loads((sfm_dir / "summary.json").read_text())
    for sub_id, keep in ((0, lambda n: n not in names), (1, lambda n: n in names)):
        rec = pycolmap.Reconstruction(whole)
        for image in list(rec.images.values()):
            if not keep(image.name):
                rec.deregister_frame(image.frame_id)
        (sfm_dir / str(sub_id)).mkdir(exist_ok=True)
        rec.write(sfm_dir / str(sub_id))
        images = [im for im in record["images"] if keep(im["name"])]
        (sfm_dir / str(sub_id) / "submodel.json").write_text(
            json.dumps(dict(record, id=sub_id, images=images, num_images=len(images)))
        )
    summary["submodels"] = [{"id": 0, "path": "0", "num_images": len(record["images"]) - len(names)},
                            {"id": 1, "path": "1", "num_images": len(names)}]  # fmt: skip
    (sfm_dir / "summary.json").write_text(json.dumps(summary))


def test_an_image_an_unreliable_submodel_holds_keeps_its_top_1_with_its_submodel(campus_walk, walk_run, tmp_path):
    """The walk's last four views split off into a submodel of their own whose top-1s scatter 175-250 m off
    (unreliable), the first of them given its true place second, 2.4 m from the reliable submodel's last
    camera: it keeps its top-1, as its submodel's placements go together (``satsfm.alignment.decide``),
    and no pick is recorded for it (picked alone, such views were drawn to other places' cameras on the
    tuning seeds: docs/experiments.md, 2026-12-24 eleventh). Picked alone, it would land 0.6 m off."""
    _, out = walk_run
    names = sorted(read_submodels(out)[0].names)
    shutil.copytree(out / "sfm", tmp_path / "sfm")
    _split_off(tmp_path / "sfm", names[-4:])
    simulated = SimulatedConfig(outlier_rate=0.0, sigma_m=0.5, sigma_deg=1.0, topk_recall=1.0)
    crossview_run(campus_walk, tmp_path, CrossviewConfig(backend="simulated", seed=3, simulated=simulated))
    hyps_path = tmp_path / "crossview" / "hypotheses.json"
    hyps = json.loads(hyps_path.read_text())
    offsets_m = ((150.0, 90.0), (-180.0, 40.0), (60.0, -240.0), (-90.0, -200.0))
    for k, (name, offset) in enumerate(zip(names[-4:], offsets_m, strict=True)):
        mine = hyps["images"][Path(name).stem]["hypotheses"]
        truth = dict(mine[0])
        for h in mine:
            h["east_m"], h["north_m"] = h["east_m"] + offset[0], h["north_m"] + offset[1]
        if k == 0:
            mine.insert(1, truth)
    hyps_path.write_text(json.dumps(hyps))
    stem = Path(names[-4]).stem

    poses = run(tmp_path, AlignConfig(register=replace(AlignConfig().register, enabled=False)))
    record = json.loads((tmp_path / "aligned" / "alignment.json").read_text())
    error_m = next(s.error_m for s in score_site(campus_walk, tmp_path / "submission" / campus_walk.name).per_image
                   if s.stem == stem)  # fmt: skip
    print(f"\n{stem}: {poses[stem].status}; {error_m:.1f} m off")
    assert poses[stem].status == "crossview-fallback: submodel unreliable"
    assert stem not in record["fallbacks"]["images"] and error_m >= 150.0
    assert all(poses[Path(n).stem].status == "aligned" for n in names[:-4])
