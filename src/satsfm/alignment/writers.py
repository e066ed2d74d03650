"""What ``satsfm align`` writes of the placed images and parts: the WRIVA-CVGL submission, the camera
GeoJSON, the merged ENU model with its origin and its points as PLY."""

from __future__ import annotations

from pathlib import Path

import pycolmap

from satsfm.alignment.poses import ImagePose
from satsfm.crossview.hypotheses import HypothesisSet
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.io.jsonfile import write_json
from satsfm.io.submission import labelled_status, prediction_from_pose, write_prediction


def write_submission(pred_dir: Path, poses: dict[str, ImagePose], hyps: HypothesisSet) -> None:
    """A WRIVA-CVGL prediction per pose (labelled when the hypotheses were simulated)."""
    for stem, pose in sorted(poses.items()):
        lat, lon, _ = hyps.frame.lla_from_enu([pose.east_m, pose.north_m, 0.0])
        status = labelled_status(pose.status, hyps.simulation)
        write_prediction(pred_dir, prediction_from_pose(stem, float(lat), float(lon), pose.cam_from_enu,
                                                        confidence=pose.confidence, status=status))  # fmt: skip


def cameras_geojson(poses: dict[str, ImagePose], hyps: HypothesisSet) -> dict:
    """The cameras as GeoJSON points (lon, lat) with heading, pitch, status, confidence, submodel and part."""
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


def write_merged_model(out_dir: Path, merged: pycolmap.Reconstruction, hyps: HypothesisSet) -> int:
    """``out_dir/aligned/model/`` (the merged model of every placed part, ENU metres),
    ``out_dir/aligned/origin.json`` and ``out_dir/export/points.ply``; returns its number of images."""
    model_dir = out_dir / "aligned" / "model"
    model_dir.mkdir(parents=True, exist_ok=True)
    merged.write(model_dir)
    write_json(out_dir / "aligned" / "origin.json", {"frame": "ENU, metres", **hyps.frame.to_dict()})
    (out_dir / "export").mkdir(parents=True, exist_ok=True)
    merged.export_PLY(str(out_dir / "export" / "points.ply"))
    return merged.num_reg_images()
