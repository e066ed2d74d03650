"""Joining models that share images (``satsfm.sfm.merge``), on two overlapping parts of a real walk model."""

from pathlib import Path

import numpy as np
import pycolmap

from satsfm.sfm import colmap
from satsfm.sfm.config import SfmConfig
from satsfm.sfm.merge import merge_overlapping
from satsfm.synthetic.generate import load_site_record

from .conftest import model_centre_errors


def _names(rec: pycolmap.Reconstruction) -> set[str]:
    return {rec.image(i).name for i in rec.reg_image_ids()}


def _part(rec: pycolmap.Reconstruction, keep: set[str], moved_by: pycolmap.Sim3d, out: Path) -> pycolmap.Reconstruction:
    """A copy of ``rec`` with only the images in ``keep``, in another frame, as read back from disk (like
    the mapper's models, it holds no unregistered images)."""
    part = pycolmap.Reconstruction(rec)
    for image_id in rec.reg_image_ids():
        if rec.image(image_id).name not in keep:
            part.deregister_frame(part.image(image_id).frame_id)
    part.transform(moved_by)
    out.mkdir()
    part.write(out)
    return pycolmap.Reconstruction(out)


def _split_walk(walk_run, num_common: int, tmp_path: Path) -> tuple[list[pycolmap.Reconstruction], list[str]]:
    result, _ = walk_run
    rec = pycolmap.Reconstruction(result.submodels[0].path)
    names = sorted(_names(rec))
    first = names[: len(names) // 2 + 1 + num_common // 2]  # one image more than the second part
    second = names[len(first) - num_common :]
    turned = pycolmap.Sim3d(2.5, pycolmap.Rotation3d(np.array([0.3, -0.2, 1.1])), np.array([4.0, -1.0, 2.0]))
    parts = [_part(rec, set(first), pycolmap.Sim3d(), tmp_path / "a"), _part(rec, set(second), turned, tmp_path / "b")]
    return parts, names


def _merge(parts, walk_run, campus_walk, tmp_path):
    _, out = walk_run
    conf = SfmConfig()
    return merge_overlapping(parts, out / "sfm" / "database.db", campus_walk / "ground", tmp_path / "merge", conf,
                             colmap.mapping_options(conf))  # fmt: skip


def test_two_parts_sharing_four_images_merge_back_into_one_metric_model(walk_run, campus_walk, tmp_path):
    parts, names = _split_walk(walk_run, 4, tmp_path)
    assert len(names) >= 10 and len(_names(parts[0]) & _names(parts[1])) == 4
    merged, tried = _merge(parts, walk_run, campus_walk, tmp_path)
    assert len(merged) == 1 and [t["result"] for t in tried] == ["merged"] and tried[0]["common"] == 4
    assert _names(merged[0]) == set(names)
    errors, _ = model_centre_errors(merged[0], load_site_record(campus_walk)[0])
    error_px = merged[0].compute_mean_reprojection_error()
    print(f"merged {len(names)} images: centre error median {np.median(errors):.3f} m, max {errors.max():.3f} m, "
          f"reprojection {error_px:.2f} px, {merged[0].num_points3D()} points")  # fmt: skip
    assert np.median(errors) <= 0.10 and errors.max() <= 0.5
    assert error_px <= 1.0
    assert merged[0].num_points3D() >= 0.8 * pycolmap.Reconstruction(walk_run[0].submodels[0].path).num_points3D()


def test_parts_sharing_two_images_stay_apart_and_share_none(walk_run, campus_walk, tmp_path):
    parts, names = _split_walk(walk_run, 2, tmp_path)
    shared = _names(parts[0]) & _names(parts[1])
    observed = {n: [p.find_image_with_name(n).num_points3D for p in parts] for n in shared}
    merged, tried = _merge(parts, walk_run, campus_walk, tmp_path)
    assert len(merged) == 2 and not tried
    assert not _names(merged[0]) & _names(merged[1])
    assert _names(merged[0]) | _names(merged[1]) == set(names)
    # each merged model is one part, less the shared images it observes fewer points of than the other part
    from_part = [next(m for m in merged if (_names(part) - shared) <= _names(m)) for part in parts]
    for name, points in observed.items():
        kept_in = [k for k in (0, 1) if name in _names(from_part[k])]
        print(f"{name}: {points[0]} / {points[1]} points in the two parts, kept in part {kept_in}")
        assert kept_in == [int(np.argmax(points))]
