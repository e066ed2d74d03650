"""Merging placed parts into one ENU model."""

import numpy as np
import pycolmap

from satsfm.alignment.merge import PlacedPart, merge_parts
from satsfm.sfm.submodel import read_submodels


def test_an_image_two_overlapping_parts_hold_is_merged_once(walk_run):
    """The campus walk's largest submodel as two parts that share its middle third of views (the second
    moved by a metre, as two overlapping submodels or the halves of a split): the merged model holds every
    registered name once, the shared ones from the first part."""
    _, out = walk_run
    submodel = read_submodels(out)[0]
    rec = pycolmap.Reconstruction(submodel.path)
    ordered = sorted(submodel.names)
    third = len(ordered) // 3
    names = [frozenset(ordered[: 2 * third]), frozenset(ordered[third:])]
    assert third >= 2 and len(names[0] & names[1]) == third
    parts = [PlacedPart(rec, n, 1.0, np.eye(3), np.array([k, 0.0, 0.0])) for k, n in enumerate(names)]
    merged = merge_parts(parts)
    merged_names = [merged.image(i).name for i in merged.reg_image_ids()]
    assert sorted(merged_names) == ordered
    for shared in names[0] & names[1]:
        first = rec.find_image_with_name(shared).projection_center()
        assert np.allclose(merged.find_image_with_name(shared).projection_center(), first)
    assert merged.num_points3D() > 0
