"""Retrieval recall against the reference: hypotheses at the truth, in a cell away, and turned."""

import numpy as np

from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.hypotheses import HypothesisSet, ImageHypotheses
from satsfm.crossview.pipeline import search_area
from satsfm.evaluation.retrieval import score_retrieval
from satsfm.geo.orientation import heading_pitch_roll_from_cam_from_enu
from satsfm.io.site import load_site


def test_recall_counts_the_rank_of_the_first_cell_holding_the_camera(campus_walk):
    site = load_site(campus_walk)
    area = search_area(site, CrossviewConfig())
    centres = np.array([c.center_enu_m for c in area.cells])
    images, expected = {}, {"at_1": 0, "at_5": 0, "heading": 0}
    for k, (stem, ext) in enumerate(sorted(site.reference_extrinsics().items())):
        east, north, _ = area.frame.enu_from_lla(ext.lat_deg, ext.lon_deg, 0.0)
        heading, _, _ = heading_pitch_roll_from_cam_from_enu(ext.cam_from_enu())
        # a wrong cell: its centre more than 40 m away along an axis (a 70 m cell then cannot hold the camera)
        far_centre = centres[np.argmax(np.abs(centres - [east, north]).max(axis=1))]
        assert np.abs(far_centre - [east, north]).max() > 40.0
        far = area.hypothesis(*far_centre, heading, 1.0, "test")
        true = area.hypothesis(east, north, heading + (40.0 if k % 2 else 10.0), 0.5, "test")
        ranked = (true, far) if k < 7 else (far, far, far, far, far, true) if k < 10 else (far, true)
        images[stem] = ImageHypotheses(stem, ranked)
        expected["at_1"] += k < 7
        expected["at_5"] += not 7 <= k < 10
        expected["heading"] += not 7 <= k < 10 and k % 2 == 0
    score = score_retrieval(HypothesisSet(site.name, area.frame, "test", images, {}), campus_walk)
    assert score.images == 14 and expected == {"at_1": 7, "at_5": 11, "heading": 6}
    assert (score.recall_at_1, score.recall_at_5, score.heading_within) == (7 / 14, 11 / 14, 6 / 14)
