"""Merging placed parts into one ENU model."""

import numpy as np
import pycolmap

from satsfm.alignment.merge import PlacedPart, merge_parts
from satsfm.sfm.submodel import read_submodels


def test_an_image_two_overlapping_parts_hold_is_merged_once(walk_run):
    """The campus walk maps into two submodels sharing a view; placed as two parts (the second moved by
    a metre), the merged model holds every registered name once, from the first part."""
    _, out = walk_run
    submodels = read_submodels(out)
    names = [set(s.names) for s in submodels]
    assert len(submodels) == 2 and names[0] & names[1]  # the walk's two models share an image
    recs = [pycolmap.Reconstruction(s.path) for s in submodels]
    parts = [PlacedPart(rec, frozenset(n), 1.0, np.eye(3), np.array([k, 0.0, 0.0])) for k, (rec, n) in
             enumerate(zip(recs, names, strict=True))]  # fmt: skip
    merged = merge_parts(parts)
    merged_names = [merged.image(i).name for i in merged.reg_image_ids()]
    assert sorted(merged_names) == sorted(names[0] | names[1])
    shared = next(iter(names[0] & names[1]))
    first = recs[0].find_image_with_name(shared).projection_center()
    assert np.allclose(merged.find_image_with_name(shared).projection_center(), first)
    assert merged.num_points3D() > 0
