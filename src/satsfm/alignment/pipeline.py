"""``satsfm align OUT``: the SfM submodels (``OUT/sfm/``) and the cross-view hypotheses
(``OUT/crossview/``) -> consensus, alignment with splits, geo-referenced poses for every image.

Writes ``OUT/consensus/summary.json``, ``OUT/aligned/alignment.json`` (parts, similarities, splits, the
unreliable submodels' weighed placements, each reliably placed camera's height above the ground
(``satsfm.alignment.heights.measured_heights_m``) where its submodel's up is trusted),
``OUT/aligned/model/`` (one COLMAP model in ENU) with ``OUT/aligned/origin.json`` (its geodetic origin),
``OUT/submission/<site>/<stem>.json`` for every ground image, ``OUT/export/cameras.geojson`` and
``points.ply``, and the baseline (the submodels aligned to the top-1 hypotheses by pycolmap's robust
Sim3, no KDE, no splits) in ``OUT/baseline/submission/<site>/``.

An unreliable submodel's placements are weighed against the reliable parts' cameras
(``satsfm.alignment.decide``). The placed parts merge into one model, bundle-adjusted with the hypotheses
that agree as position priors when ``refine`` is on (``satsfm.alignment.refine``); the images no part
placed are then registered into it by their verified matches where they can
(``satsfm.alignment.register``); with ``pick`` on, each of the rest that SfM did not register takes the
hypothesis that its rank and the placed cameras back most (``satsfm.alignment.pick``).

Per image ``status``: ``aligned`` (in a reliable part), ``aligned-outlier`` (kept with its submodel's
alignment though no hypothesis agrees), ``aligned-decided`` (in an unreliable submodel, placed by the one
of its placements the reliable parts do not contradict), ``aligned-registered`` (registered into the
merged model by absolute pose), ``crossview-fallback`` (not registered, its submodel is unreliable, or it
is an outlier of a submodel whose up is not trusted: one of its cross-view hypotheses, the top-1 unless
the status says which), each with a confidence in [0, 1]; ``alignment.json`` records each fallback's pick.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import pycolmap

from satsfm.alignment.baseline import baseline_poses
from satsfm.alignment.decide import PlacedCamera, Weighing, weigh_placements
from satsfm.alignment.heights import camera_heights_level, levelled_points, measured_heights_m
from satsfm.alignment.merge import PlacedPart, merge_parts
from satsfm.alignment.pick import pick_hypothesis
from satsfm.alignment.poses import ImagePose, fallback_pose, hypothesis_arrays, poses_of_submodel
from satsfm.alignment.refine import consensus_priors, poses_in_model, refine_with_priors
from satsfm.alignment.register import Registration, register_images
from satsfm.alignment.split import AlignConfig, AlignedPart, Covisibility, align_with_splits
from satsfm.alignment.writers import cameras_geojson, write_merged_model, write_submission
from satsfm.crossview.hypotheses import HypothesisSet, read_hypotheses
from satsfm.errors import SatsfmError
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.io.jsonfile import write_json
from satsfm.sfm.colmap import read_verified_pairs
from satsfm.sfm.submodel import Submodel, has_trusted_up, read_submodels

log = logging.getLogger(__name__)


def covisibility(rec: pycolmap.Reconstruction, names: list[str]) -> Covisibility:
    """The ids of the 3D points each image ``names`` observes in ``rec``."""
    by_name = {image.name: image for image in rec.images.values()}
    return Covisibility(tuple(frozenset(p.point3D_id for p in by_name[name].points2D if p.has_point3D())
                              for name in names))  # fmt: skip


def _part_record(submodel: int, stems: list[str], part: AlignedPart) -> dict:
    """What ``alignment.json`` keeps of an aligned part."""
    return {
        "submodel": submodel, "part": part.path, "images": [stems[i] for i in part.images],
        "reason": part.reason, "inherited": part.inherited, "confidence": part.confidence,
        "num_outliers": int(part.outlier.sum()),
        "reassigned": [] if part.reassigned is None else [stems[i] for i in part.images[part.reassigned]],
        "similarity": None if part.similarity is None else {
            "scale": part.similarity.scale, "yaw_deg": part.similarity.yaw_deg,
            "translation_m": part.similarity.translation.tolist()},
    }  # fmt: skip


def registered_pose(stem: str, reg: Registration, poses: dict[str, ImagePose]) -> ImagePose:
    """The pose of an image registered into the merged model, its confidence that of the placed image it
    shares the most inliers with times its inliers' fraction of the correspondences."""
    via = max(reg.matched, key=reg.matched.__getitem__)
    confidence = poses[Path(via).stem].confidence * reg.num_inliers / reg.num_correspondences
    east, north, up = (float(v) for v in reg.centre_enu_m)
    status = (f"aligned-registered: absolute pose, {reg.num_inliers} of {reg.num_correspondences} 2D-3D matches "
              f"through {sum(n > 0 for n in reg.matched.values())} placed image(s)")  # fmt: skip
    return ImagePose(stem, east, north, up, reg.cam_from_enu, float(confidence), status, None, None)


@dataclass(frozen=True)
class _Weak:
    """An unreliable submodel left to ``weigh_placements``."""

    sub: Submodel
    stems: list[str]
    q: np.ndarray
    yaw_deg: np.ndarray
    heights_level: np.ndarray | None


def _decided(weak: list[_Weak], poses: dict[str, ImagePose], hyps: HypothesisSet, database: Path,
             conf: AlignConfig) -> tuple[list[tuple[Submodel, AlignedPart]], list[dict]]:  # fmt: skip
    """The unreliable submodels that a placement of theirs, weighed against the reliably placed cameras,
    decides (``satsfm.alignment.decide``), each with the part of its images that agree with it; and the
    record of every weighing."""
    placed = [PlacedCamera(p.stem, p.east_m, p.north_m, heading_pitch_roll_from_cam_from_enu(p.cam_from_enu)[0])
              for p in poses.values() if p.status == "aligned"]  # fmt: skip
    if not weak or not placed or not conf.decide.enabled:
        return [], []
    verified = {frozenset(Path(n).stem for n in pair.names)
                for pair in read_verified_pairs(database, conf.register.min_pair_inliers)}  # fmt: skip
    decided, records = [], []
    for w in weak:
        weighing = Weighing(conf.outlier_threshold_m, conf.consensus, conf.height, w.heights_level)
        weighed = weigh_placements(w.q, w.yaw_deg, hypothesis_arrays(hyps, w.stems), w.stems, placed, verified,
                                   conf.decide, weighing)  # fmt: skip
        records.append({"submodel": w.sub.id} | weighed.record())
        if weighed.decided is not None:
            chosen = weighed.placements[weighed.decided]
            images = np.flatnonzero(chosen.agreeing)
            decided.append((w.sub, AlignedPart(str(w.sub.id), images, chosen.similarity, chosen.confidence,
                                               f"decided: {weighed.reason}", np.zeros(len(images), bool))))  # fmt: skip
    return decided, records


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
    fallback_reasons: dict[str, str] = {}
    consensus_records: list[dict] = []
    part_records: list[dict] = []
    weak: list[_Weak] = []
    heights_m: dict[str, float] = {}  # each placed camera's height above the ground, for the cross-view stage
    for sub in submodels:
        stems = [Path(n).stem for n in sub.names]
        q = np.array([im.xy for im in sub.images])
        yaw = np.array([im.yaw_deg for im in sub.images])
        # An untrusted up (a bent model: look-alikes glued) levels the geometry wrong, so its outliers are
        # not carried with the part that aligned, and its cameras' heights say nothing of a part's scale.
        trusted_up = has_trusted_up(sub)
        points = levelled_points(sub, recs[sub.id], conf.height) if trusted_up else None
        heights = camera_heights_level(sub, recs[sub.id], points, conf.height) if points is not None else None
        parts = align_with_splits(q, yaw, hypothesis_arrays(hyps, stems), conf, path=str(sub.id),
                                  carry_outliers=trusted_up, covisibility=covisibility(recs[sub.id], sub.names),
                                  heights_level=heights)  # fmt: skip
        head = parts[0]
        consensus_records.append({"submodel": sub.id, "num_images": len(stems), "confidence": head.confidence,
                                  "reliable": head.reason == "ok", "reason": head.reason})  # fmt: skip
        part_records += [_part_record(sub.id, stems, part) for part in parts]
        reliable = [p for p in parts if p.similarity is not None and (p.reason == "ok" or p.inherited)]
        if not reliable:
            weak.append(_Weak(sub, stems, q, yaw, heights))
        untrusted.update(stems[i] for p in parts[1:] if p.similarity is None for i in p.images)
        sub_poses, sub_placed = poses_of_submodel(sub, recs[sub.id], reliable)
        placed += sub_placed
        for pose in sub_poses:
            poses.setdefault(pose.stem, pose)
        z_level = np.array([im.z for im in sub.images])
        for part in reliable if points is not None else []:
            assert part.similarity is not None and points is not None
            measured = measured_heights_m(q[part.images], z_level[part.images], points.xyz, part.similarity.scale,
                                          conf.height)  # fmt: skip
            heights_m |= {stems[i]: round(float(h), 3) for i, h in zip(part.images, measured, strict=True)
                          if np.isfinite(h)}  # fmt: skip
    decided, decisions = _decided(weak, poses, hyps, out_dir / "sfm" / "database.db", conf)
    for sub, part in decided:
        stems = [Path(n).stem for n in sub.names]
        part_records.append(_part_record(sub.id, stems, part))
        sub_poses, sub_placed = poses_of_submodel(sub, recs[sub.id], [part])
        placed += sub_placed
        status = f"aligned-decided: {part.reason.removeprefix('decided: ')}"
        for pose in sub_poses:
            poses.setdefault(pose.stem, replace(pose, status=status))
    for stem in sorted(hyps.images):
        if stem not in poses:
            if stem in untrusted:
                reason = "outlier of a submodel whose up is not trusted"
            else:
                reason = "submodel unreliable" if stem in registered else "not registered by SfM"
            fallback_reasons[stem] = reason
            poses[stem] = fallback_pose(stem, hyps, reason)

    priors = consensus_priors(poses, hyps, conf.consensus, conf.refine)
    merged, refinement = refine_with_priors(merge_parts(placed), priors, conf.refine)
    if refinement["refined"]:
        poses = poses_in_model(poses, merged)
    fallbacks = sorted(fallback_reasons)
    registrations = register_images(merged, out_dir / "sfm" / "database.db", fallbacks, conf.register)
    poses |= {stem: registered_pose(stem, reg, poses) for stem, reg in registrations.items()}
    picks: dict[str, dict] = {}
    standing = [p for p in poses.values() if p.status == "aligned" or p.status.startswith("aligned-registered")]
    placed_en_m = np.array([(p.east_m, p.north_m) for p in standing]).reshape(-1, 2)
    # an image its submodel holds goes with its submodel's decision; only one SfM did not register picks alone
    for stem in (s for s in fallbacks if s not in registrations and s not in registered and conf.pick.enabled):
        pick = pick_hypothesis(hypothesis_arrays(hyps, [stem]), placed_en_m, conf.consensus.rank_weight_decay,
                               conf.pick)  # fmt: skip
        picks[stem] = {"hypothesis": pick.index, "share": pick.share, "placed_near": pick.placed_near}
        if pick.index:
            k, count, near = pick.index + 1, len(hyps.images[stem].hypotheses), pick.placed_near
            reason = f"{fallback_reasons[stem]}; its hypothesis {k} of {count}, {near:.1f} placed cameras near it"
            poses[stem] = fallback_pose(stem, hyps, reason, pick.index, pick.share)

    site = hyps.site
    write_json(out_dir / "consensus" / "summary.json", {"submodels": consensus_records})
    splits = [p for p in part_records if "." in p["part"]]
    settings = {"outlier_threshold_m": conf.outlier_threshold_m, "min_outliers_to_split": conf.min_outliers_to_split}
    registration = {
        "candidates": sorted(fallbacks),
        "registered": {stem: reg.record() for stem, reg in sorted(registrations.items())},
    }
    fallback_picks = {"config": asdict(conf.pick), "images": dict(sorted(picks.items()))}
    write_json(out_dir / "aligned" / "alignment.json", {
        "simulation": hyps.simulation, "config": settings, "parts": part_records, "splits": splits,
        "refinement": refinement, "decisions": decisions, "registration": registration, "fallbacks": fallback_picks,
        "camera_heights_m": dict(sorted(heights_m.items()))})  # fmt: skip
    write_submission(out_dir / "submission" / site, poses, hyps)
    write_json(out_dir / "export" / "cameras.geojson", cameras_geojson(poses, hyps))
    merged_images = write_merged_model(out_dir, merged, hyps)
    baseline = baseline_poses(submodels, recs, hyps, conf.outlier_threshold_m)
    for stem in hyps.images:
        baseline.setdefault(stem, fallback_pose(stem, hyps, "baseline could not align it"))
    write_submission(out_dir / "baseline" / "submission" / site, baseline, hyps)
    counts = {s: sum(p.status.startswith(s) for p in poses.values())
              for s in ("aligned", "aligned-registered", "crossview-fallback")}  # fmt: skip
    refined = (f"refined with {refinement['num_priors']} position priors, cameras moved "
               f"{refinement['moved_median_m']:.2f} m in the median" if refinement["refined"]
               else f"not refined ({refinement['reason']})")  # fmt: skip
    log.info("align: %d images: %d aligned (%d registered by matches), %d cross-view fallback; %d submodel(s), "
             "%d unreliable, %d split(s); merged model %d images, %s -> %s", len(poses), counts["aligned"],
             counts["aligned-registered"], counts["crossview-fallback"],
             len(submodels), sum(not r["reliable"] for r in consensus_records), len(splits), merged_images, refined,
             out_dir / "submission" / site)  # fmt: skip
    return poses
