"""What later stages need of a COLMAP submodel: its up direction, and every image levelled to a 2-D
centre and yaw.

Levelling: the cameras' right vectors (first row of ``cam_from_model``'s rotation) of upright photos
are horizontal however they pitch; the up direction is the one most orthogonal to all of them, with
the camera up vectors (minus the second row: camera y points down) deciding the rest and the sign.
``level_from_model`` rotates it onto +z with the smallest rotation. In the levelled frame a camera's yaw
is the azimuth of its optical axis, clockwise from +y, like a heading whose north is unknown; its pitch
and roll are those of ``satsfm.geo.orientation`` about the levelled frame (the SfM gravity the
cross-view matcher takes instead of searching pitch).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu, rotation_onto_z
from satsfm.io.jsonfile import read_json_object, write_json
from satsfm.io.wriva import WrivaIntrinsics
from satsfm.sfm.colmap import intrinsics_from_camera

SUBMODEL_JSON = "submodel.json"


def robust_up(
    rights: np.ndarray,
    ups: np.ndarray,
    centres: np.ndarray,
    max_roll_deg: float = 10.0,
    iterations: int = 3,
    min_spread_ratio: float = 0.05,
) -> np.ndarray:
    """The up direction of a model from its cameras' right and up unit vectors and centres, all ``(N, 3)``.

    Upright photos keep their right vector horizontal however much they pitch, and people walk on
    roughly level ground, so up is the direction most orthogonal to every right vector and to the
    directions the centres spread along: the smallest eigenvector of ``sum r r^T + S``, with ``S`` the
    centres' scatter (``sum d d^T / mean |d|^2``, ``d`` a centre minus their mean) kept only along its
    principal directions of at least ``min_spread_ratio`` of the largest variance. The small ones are
    the camera heights and the jitter across a straight walk, noise of the same size in every direction
    (camera heights vary by decimetres), which would otherwise pick up among them. A small term ``0.01 *
    sum (I - u u^T)`` pulling towards the camera ups decides what is left free (a few cameras facing one
    way on one spot). Cameras rolled more than ``max_roll_deg`` from the estimate are dropped and the
    estimate redone. The sign follows the ups.
    """
    keep = np.ones(len(rights), bool)
    up = ups.mean(axis=0)
    d = centres - centres.mean(axis=0)
    variance, directions = np.linalg.eigh(d.T @ d / max(float((d**2).sum(axis=1).mean()), 1e-12))
    major = variance >= min_spread_ratio * variance[-1]
    spread = (directions[:, major] * variance[major]) @ directions[:, major].T
    for _ in range(iterations):
        r, u = rights[keep], ups[keep]
        m = r.T @ r + spread + 0.01 * (len(u) * np.eye(3) - u.T @ u)
        up = np.linalg.eigh(m)[1][:, 0]
        up *= np.sign(up @ u.sum(axis=0)) or 1.0
        roll_ok = np.abs(rights @ up) <= np.sin(np.radians(max_roll_deg))
        if roll_ok.sum() < 2 or (roll_ok == keep).all():
            break
        keep = roll_ok
    return up / np.linalg.norm(up)


@dataclass(frozen=True)
class LevelledImage:
    name: str
    xy: tuple[float, float]  # levelled centre, model units
    z: float
    yaw_deg: float  # clockwise from levelled +y
    tilt_deg: float  # angle between the camera's up and the model's up
    pitch_deg: float | None = None  # None in a submodel.json written before pitch and roll were recorded
    roll_deg: float | None = None
    camera: dict | None = None
    """The image's COLMAP camera after SfM: ``{model, width, height, params}`` (COLMAP pixel convention)."""

    @property
    def intrinsics(self) -> WrivaIntrinsics | None:
        """The camera as OpenCV intrinsics (``sfm.colmap.intrinsics_from_camera``), when recorded."""
        if self.camera is None:
            return None
        c = self.camera
        return intrinsics_from_camera(c["model"], c["width"], c["height"], c["params"])


@dataclass(frozen=True)
class Submodel:
    """One COLMAP submodel's summary, written as ``<dir>/submodel.json`` beside the binary model."""

    id: int
    path: Path
    up_model: np.ndarray
    level_from_model: np.ndarray
    images: tuple[LevelledImage, ...]
    num_points3d: int
    mean_reprojection_error_px: float

    @property
    def names(self) -> list[str]:
        return [im.name for im in self.images]

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "num_images": len(self.images),
            "num_points3D": self.num_points3d,
            "mean_reprojection_error_px": self.mean_reprojection_error_px,
            "up_model": self.up_model.tolist(),
            "level_from_model": self.level_from_model.tolist(),
            "images": [
                {"name": im.name, "stem": Path(im.name).stem, "xy_level": list(im.xy), "z_level": im.z,
                 "yaw_level_deg": im.yaw_deg, "tilt_deg": im.tilt_deg, "pitch_deg": im.pitch_deg,
                 "roll_deg": im.roll_deg, "camera": im.camera}
                for im in self.images
            ],
        }  # fmt: skip


def summarize_reconstruction(rec: pycolmap.Reconstruction, submodel_id: int, path: Path) -> Submodel:
    ids = sorted(rec.reg_image_ids(), key=lambda i: rec.image(i).name)
    rotations = np.array([rec.image(i).cam_from_world().rotation.matrix() for i in ids])
    centres = np.array([rec.image(i).projection_center() for i in ids])
    ups = -rotations[:, 1, :]
    up = robust_up(rotations[:, 0, :], ups, centres)
    level_from_model = rotation_onto_z(up)
    images = []
    for name_id, R, c, cam_up in zip(ids, rotations, centres, ups, strict=True):
        p = level_from_model @ c
        yaw, pitch, roll = heading_pitch_roll_from_cam_from_enu(R @ level_from_model.T)
        camera = rec.cameras[rec.image(name_id).camera_id]
        images.append(LevelledImage(
            name=rec.image(name_id).name,
            xy=(float(p[0]), float(p[1])),
            z=float(p[2]),
            yaw_deg=yaw,
            tilt_deg=float(np.degrees(np.arccos(np.clip(cam_up @ up / np.linalg.norm(cam_up), -1, 1)))),
            pitch_deg=pitch,
            roll_deg=roll,
            camera={"model": camera.model.name, "width": int(camera.width), "height": int(camera.height),
                    "params": [float(v) for v in camera.params]},
        ))  # fmt: skip
    return Submodel(submodel_id, path, up, level_from_model, tuple(images), rec.num_points3D(),
                    float(rec.compute_mean_reprojection_error()))  # fmt: skip


def write_submodel(rec: pycolmap.Reconstruction, submodel_id: int, out_dir: Path) -> Submodel:
    """Write the binary COLMAP model and its ``submodel.json`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rec.write(out_dir)
    sub = summarize_reconstruction(rec, submodel_id, out_dir)
    write_json(out_dir / SUBMODEL_JSON, sub.to_dict())
    return sub


def read_submodel(model_dir: str | Path) -> Submodel:
    model_dir = Path(model_dir)
    d = read_json_object(model_dir / SUBMODEL_JSON)
    images = tuple(LevelledImage(im["name"], tuple(im["xy_level"]), im["z_level"], im["yaw_level_deg"], im["tilt_deg"],
                                 im.get("pitch_deg"), im.get("roll_deg"), im.get("camera"))
                   for im in d["images"])  # fmt: skip
    return Submodel(d["id"], model_dir, np.array(d["up_model"]), np.array(d["level_from_model"]), images,
                    d["num_points3D"], d["mean_reprojection_error_px"])  # fmt: skip


def read_submodels(out_dir: str | Path) -> list[Submodel]:
    """The submodels of a run folder's SfM stage (``OUT/sfm/summary.json``), largest first."""
    sfm_dir = Path(out_dir) / "sfm"
    return [read_submodel(sfm_dir / s["path"]) for s in read_json_object(sfm_dir / "summary.json")["submodels"]]


def has_trusted_up(sub: Submodel, max_median_tilt_deg: float = 10.0) -> bool:
    """Whether ``sub``'s up can be trusted for gravity and ground: its cameras tilt from it by at most
    ``max_median_tilt_deg`` in the median. Otherwise the up is wrong (a model bent by glued look-alikes:
    campus, 60 views, median 12.5 deg, pitch errors median 7.8 deg) or the photos are not upright."""
    return bool(sub.images) and float(np.median([im.tilt_deg for im in sub.images])) <= max_median_tilt_deg


def gravity_pitch_roll_deg(submodels: Iterable[Submodel]) -> dict[str, tuple[float, float]]:
    """Each registered image's pitch and roll about its submodel's up (the first submodel holding it),
    for the cross-view matcher; images of a submodel.json without them are left out, and so are the
    submodels without a trusted up (``has_trusted_up``): there the matcher searches pitch instead."""
    return {stem: (pitch, roll) for stem, (_, pitch, roll) in gravity_by_submodel(submodels).items()}


def gravity_by_submodel(submodels: Iterable[Submodel]) -> dict[str, tuple[int, float, float]]:
    """``gravity_pitch_roll_deg`` with the id of the submodel each image's gravity comes from: stem ->
    (submodel id, pitch deg, roll deg)."""
    out: dict[str, tuple[int, float, float]] = {}
    for sub in submodels:
        if not has_trusted_up(sub):
            continue
        for im in sub.images:
            if im.pitch_deg is not None and im.roll_deg is not None:
                out.setdefault(Path(im.name).stem, (sub.id, im.pitch_deg, im.roll_deg))
    return out


def intrinsics_of_submodels(submodels: Iterable[Submodel]) -> dict[str, WrivaIntrinsics]:
    """Each registered image's camera as SfM refined it (the first submodel holding it), by stem."""
    out: dict[str, WrivaIntrinsics] = {}
    for sub in submodels:
        for im in sub.images:
            k = im.intrinsics
            if k is not None:
                out.setdefault(Path(im.name).stem, k)
    return out
