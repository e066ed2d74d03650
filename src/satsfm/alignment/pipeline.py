"""``satsfm align OUT``: the SfM submodels (``OUT/sfm/``) and the cross-view hypotheses
(``OUT/crossview/``) -> consensus, alignment with splits, geo-referenced poses for every image.

Writes ``OUT/consensus/summary.json``, ``OUT/aligned/alignment.json`` (parts, similarities, splits),
``OUT/aligned/model/`` (one COLMAP model in ENU) with ``OUT/aligned/origin.json`` (its geodetic origin),
``OUT/submission/<site>/<stem>.json`` for every ground image, ``OUT/export/cameras.geojson`` and
``points.ply``, and the
baseline (the submodels aligned to the top-1 hypotheses by pycolmap's robust Sim3, no KDE, no splits)
in ``OUT/baseline/submission/<site>/``.

Per image ``status``: ``aligned`` (in a reliable part), ``aligned-outlier`` (kept with its submodel's
alignment though no hypothesis agrees), ``crossview-fallback`` (not registered, its submodel is
unreliable, or it is an outlier of a submodel whose up is not trusted: its top-1 cross-view hypothesis),
each with a confidence in [0, 1].
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from satsfm.alignment.merge import PlacedPart, merge_parts
from satsfm.alignment.split import AlignConfig, AlignedPart, align_with_splits
from satsfm.consensus.kde import Hypotheses
from satsfm.crossview.hypotheses import HypothesisSet, read_hypotheses
from satsfm.errors import SatsfmError
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu, rot_z_deg
from satsfm.geo.similarity import Similarity, robust_sim3d
from satsfm.io.jsonfile import write_json
from satsfm.io.submission import labelled_status, prediction_from_pose, write_prediction
from satsfm.sfm.submodel import Submodel, has_trusted_up, read_submodels

log = logging.getLogger(__name__)

CAMERA_HEIGHT_M = 1.6


@dataclass(frozen=True)
class ImagePose:
    stem: str
    east_m: float
    north_m: float
    up_m: float
    cam_from_enu: np.ndarray
    confidence: float
    status: str
    submodel: int | None
    part: str | None


def _hypothesis_arrays(hyps: HypothesisSet, stems: list[str]) -> Hypotheses:
    k = max((len(hyps.images[s].hypotheses) for s in stems if s in hyps.images), default=1)
    en = np.full((len(stems), k, 2), np.nan)
    hd = np.full((len(stems), k), np.nan)
    for i, stem in enumerate(stems):
        im = hyps.images.get(stem)
        for j, h in enumerate(im.hypotheses if im else ()):
            en[i, j] = (h.east_m, h.north_m)
            hd[i, j] = h.heading_deg
    return Hypotheses(en, hd)


def _enu_from_level(part: AlignedPart, z_level: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(scale, 3x3 rotation, translation) taking levelled coordinates to ENU: the part's 4-DoF
    similarity, and heights put so that the median camera stands ``CAMERA_HEIGHT_M`` above ENU up = 0."""
    sim = part.similarity
    rotation = rot_z_deg(-sim.yaw_deg)  # clockwise by the yaw, about up
    up0 = CAMERA_HEIGHT_M - sim.scale * float(np.median(z_level))
    return sim.scale, rotation, np.array([sim.translation[0], sim.translation[1], up0])


def _poses_of_submodel(sub: Submodel, rec: pycolmap.Reconstruction,
                       parts: list[AlignedPart]) -> tuple[list[ImagePose], list[PlacedPart]]:  # fmt: skip
    by_name = {rec.image(i).name: rec.image(i) for i in rec.reg_image_ids()}
    z_level = np.array([im.z for im in sub.images])
    poses, placed = [], []
    for part in parts:
        scale, rotation, translation = _enu_from_level(part, z_level)
        enu_from_model = rotation @ sub.level_from_model
        names = frozenset(sub.images[i].name for i in part.images)
        placed.append(PlacedPart(rec, names, scale, enu_from_model, translation))
        for idx, is_outlier in zip(part.images, part.outlier, strict=True):
            image = sub.images[idx]
            centre, cam_from_enu = placed[-1].place(by_name[image.name])
            status = "aligned-outlier" if is_outlier else "aligned"
            confidence = float(np.clip(part.confidence * (0.3 if is_outlier else 1.0), 0.0, 1.0))
            east, north, up = (float(v) for v in centre)
            poses.append(ImagePose(Path(image.name).stem, east, north, up, cam_from_enu, confidence, status, sub.id,
                                   part.path))  # fmt: skip
    return poses, placed


def _fallback(stem: str, hyps: HypothesisSet, reason: str) -> ImagePose:
    im = hyps.images[stem]
    top = im.top
    return ImagePose(stem, top.east_m, top.north_m, CAMERA_HEIGHT_M, im.top_cam_from_enu(), 0.5 * im.confidence,
                     f"crossview-fallback: {reason}", None, None)  # fmt: skip


def robust_sim3_to_xy(src_xyz: np.ndarray, dst_xy: np.ndarray, threshold_m: float, seed: int = 0) -> Similarity | None:
    """pycolmap's LO-RANSAC Sim3 (the estimator behind its alignment to locations) from 3-D points to
    horizontal targets put at the camera height, or None when it finds none.

    The targets get 1 cm of seeded height jitter: the estimator returns None for exactly coplanar ones."""
    rng = np.random.default_rng(seed)
    dst = np.column_stack([dst_xy, CAMERA_HEIGHT_M + rng.normal(0.0, 0.01, len(dst_xy))])
    return robust_sim3d(src_xyz, dst, threshold_m, seed)


def _baseline_poses(submodels: list[Submodel], recs: dict[int, pycolmap.Reconstruction], hyps: HypothesisSet,
                    threshold_m: float) -> dict[str, ImagePose]:  # fmt: skip
    """Each submodel's camera centres aligned to the top-1 positions by ``robust_sim3_to_xy`` (COLMAP
    model_aligner style: no KDE, no splits)."""
    poses = {}
    for sub in submodels:
        rec = recs[sub.id]
        names = [n for n in sub.names if Path(n).stem in hyps.images]
        if len(names) < 3:
            continue
        images = [rec.find_image_with_name(n) for n in names]
        centres = np.array([im.projection_center() for im in images])
        targets = np.array([[hyps.images[Path(n).stem].top.east_m, hyps.images[Path(n).stem].top.north_m]
                            for n in names])  # fmt: skip
        enu_from_model = robust_sim3_to_xy(centres, targets, threshold_m)
        if enu_from_model is None:
            continue
        part = PlacedPart(rec, frozenset(names), enu_from_model.scale, enu_from_model.rotation,
                          enu_from_model.translation)  # fmt: skip
        for name, image in zip(names, images, strict=True):
            centre, cam_from_enu = part.place(image)
            poses[Path(name).stem] = ImagePose(Path(name).stem, float(centre[0]), float(centre[1]), float(centre[2]),
                                               cam_from_enu, 0.5, "baseline-aligned", sub.id, None)  # fmt: skip
    return poses


def _write_submission(pred_dir: Path, poses: dict[str, ImagePose], hyps: HypothesisSet) -> None:
    for stem, pose in sorted(poses.items()):
        lat, lon, _ = hyps.frame.lla_from_enu([pose.east_m, pose.north_m, 0.0])
        status = labelled_status(pose.status, hyps.simulation)
        write_prediction(pred_dir, prediction_from_pose(stem, float(lat), float(lon), pose.cam_from_enu,
                                                        confidence=pose.confidence, status=status))  # fmt: skip


def _geojson(poses: dict[str, ImagePose], hyps: HypothesisSet) -> dict:
    features = []
    for stem, pose in sorted(poses.items()):
        lat, lon, _ = hyps.frame.lla_from_enu([pose.east_m, pose.north_m, 0.0])
        heading, pitch, _ = heading_pitch_roll_from_cam_from_enu(pose.cam_from_enu)
        features.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [float(lon), float(lat)]},
                         "properties": {"stem": stem, "heading_deg": heading, "pitch_deg": pitch,
                                        "east_m": pose.east_m, "north_m": pose.north_m, "status": pose.status,
                                        "confidence": pose.confidence, "submodel": pose.submodel,
                                        "part": pose.part}})  # fmt: skip
    return {"type": "FeatureCollection", "features": features}


def run(out_dir: str | Path, conf: AlignConfig | None = None) -> dict[str, ImagePose]:
    """Align every submodel of a run folder and write the outputs; returns the pose of every image."""
    conf = conf or AlignConfig()
    out_dir = Path(out_dir)
    sfm_summary_path = out_dir / "sfm" / "summary.json"
    hyp_path = out_dir / "crossview" / "hypotheses.json"
    for path, stage in ((sfm_summary_path, "sfm"), (hyp_path, "crossview")):
        if not path.exists():
            raise SatsfmError(f"{out_dir}: no {stage} results ({path} is missing); run `satsfm {stage}` first")
    hyps = read_hypotheses(hyp_path)
    submodels = read_submodels(out_dir)
    recs = {sub.id: pycolmap.Reconstruction(sub.path) for sub in submodels}
    registered = {Path(n).stem for sub in submodels for n in sub.names}

    poses: dict[str, ImagePose] = {}
    placed: list[PlacedPart] = []
    untrusted: set[str] = set()  # outliers not carried: their submodel's up is not trusted
    consensus_records, part_records = [], []
    for sub in submodels:
        stems = [Path(n).stem for n in sub.names]
        q = np.array([im.xy for im in sub.images])
        yaw = np.array([im.yaw_deg for im in sub.images])
        # An untrusted up (a bent model: look-alikes glued) levels the geometry wrong, so its outliers are
        # not carried with the part that aligned (campus, 60 views: 50 of 60 carried by 10, P90 486 m).
        parts = align_with_splits(q, yaw, _hypothesis_arrays(hyps, stems), conf, path=str(sub.id),
                                  carry_outliers=has_trusted_up(sub))  # fmt: skip
        head = parts[0]
        consensus_records.append({"submodel": sub.id, "num_images": len(stems), "confidence": head.confidence,
                                  "reliable": head.reason == "ok", "reason": head.reason})  # fmt: skip
        for part in parts:
            part_records.append({
                "submodel": sub.id, "part": part.path, "images": [stems[i] for i in part.images],
                "reason": part.reason, "inherited": part.inherited, "confidence": part.confidence,
                "num_outliers": int(part.outlier.sum()),
                "similarity": None if part.similarity is None else {
                    "scale": part.similarity.scale, "yaw_deg": part.similarity.yaw_deg,
                    "translation_m": part.similarity.translation.tolist()},
            })  # fmt: skip
        reliable = [p for p in parts if p.similarity is not None and (p.reason == "ok" or p.inherited)]
        untrusted.update(stems[i] for p in parts[1:] if p.similarity is None for i in p.images)
        sub_poses, sub_placed = _poses_of_submodel(sub, recs[sub.id], reliable)
        placed += sub_placed
        for pose in sub_poses:
            poses.setdefault(pose.stem, pose)
    for stem in sorted(hyps.images):
        if stem not in poses:
            if stem in untrusted:
                reason = "outlier of a submodel whose up is not trusted"
            else:
                reason = "submodel unreliable" if stem in registered else "not registered by SfM"
            poses[stem] = _fallback(stem, hyps, reason)

    site = hyps.site
    write_json(out_dir / "consensus" / "summary.json", {"submodels": consensus_records})
    splits = [p for p in part_records if "." in p["part"]]
    settings = {"outlier_threshold_m": conf.outlier_threshold_m, "min_outliers_to_split": conf.min_outliers_to_split}
    write_json(out_dir / "aligned" / "alignment.json", {"simulation": hyps.simulation, "config": settings,
                                                        "parts": part_records, "splits": splits})  # fmt: skip
    _write_submission(out_dir / "submission" / site, poses, hyps)
    write_json(out_dir / "export" / "cameras.geojson", _geojson(poses, hyps))
    merged = merge_parts(placed)
    model_dir = out_dir / "aligned" / "model"
    model_dir.mkdir(parents=True, exist_ok=True)
    merged.write(model_dir)
    write_json(out_dir / "aligned" / "origin.json", {"frame": "ENU, metres", **hyps.frame.to_dict()})
    merged.export_PLY(str(out_dir / "export" / "points.ply"))
    baseline = _baseline_poses(submodels, recs, hyps, conf.outlier_threshold_m)
    for stem in hyps.images:
        baseline.setdefault(stem, _fallback(stem, hyps, "baseline could not align it"))
    _write_submission(out_dir / "baseline" / "submission" / site, baseline, hyps)
    counts = {s: sum(p.status.startswith(s) for p in poses.values()) for s in ("aligned", "crossview-fallback")}
    log.info("align: %d images: %d aligned, %d cross-view fallback; %d submodel(s), %d unreliable, %d split(s); "
             "merged model %d images, %d points -> %s", len(poses), counts["aligned"], counts["crossview-fallback"],
             len(submodels), sum(not r["reliable"] for r in consensus_records), len(splits), merged.num_reg_images(),
             merged.num_points3D(), out_dir / "submission" / site)  # fmt: skip
    return poses
