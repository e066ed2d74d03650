"""The classical matcher's acceptance on the generator's default campus (slow)."""

import json

import numpy as np
import pytest

from satsfm.crossview.hypotheses import read_hypotheses
from satsfm.geo.angles import angle_diff_deg
from satsfm.io.site import load_site
from satsfm.run import run
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.generate import load_site_record, synthesize_site
from tests.conftest import FIRST_COLLECTION

pytestmark = pytest.mark.slow


def _errors(run_dir, site_dir):
    """Per image: the top-1's horizontal and heading errors and the best horizontal error of its top 5."""
    hyps = read_hypotheses(run_dir / "crossview" / "hypotheses.json")
    refs = load_site(site_dir).reference_extrinsics()
    record, _ = load_site_record(site_dir)
    rows = []
    for stem, im in hyps.images.items():
        east, north, _ = hyps.frame.enu_from_lla(refs[stem].lat_deg, refs[stem].lon_deg, 0.0)
        d = [float(np.hypot(h.east_m - east, h.north_m - north)) for h in im.hypotheses]
        heading_error = angle_diff_deg(im.top.heading_deg, record["images"][stem]["heading_true_deg"])
        rows.append((d[0], abs(float(heading_error)), min(d)))
    return np.array(rows)


@pytest.mark.parametrize("collection", ["first", "default"])
def test_the_campus_is_localized_after_the_doppelganger_pass(tmp_path, collection):
    """``satsfm synth campus`` (60 views, the full loop: both buildings of each identical pair seen).
    A single pass glues the look-alikes in SfM; the second pass, pruned by the first's top-1s, maps the
    loop as one model, and the matcher gets SfM's gravity and ground. On the generator's first collection
    (one 70 deg pinhole) the matcher's acceptance holds: measured top-1 93%, best of 5 98%, median 0.51 m /
    0.6 deg. On the default three devices (seed 0: 51-56 deg along their long sides, a portrait one) it
    does not: both passes 43% / 47%, median 39 m (docs/experiments.md); this guards that figure."""
    knobs = FIRST_COLLECTION if collection == "first" else {}
    site_dir = synthesize_site(SynthConfig(scenario="campus", **knobs), tmp_path / "site")
    run(site_dir, tmp_path / "run")
    passes = json.loads((tmp_path / "run" / "passes.json").read_text())
    # the second pass's own hypotheses: set aside, or before its cameras' measured heights when those were kept
    second_pass = tmp_path / "run" / ("second" if passes["kept"] == "first" else
                                      "unmeasured" if passes["heights"]["kept"] else "")  # fmt: skip
    for label, folder in (("first pass", tmp_path / "run" / "first"), ("second pass", second_pass)):
        e = _errors(folder, site_dir)
        print(f"{collection} collection, {label}: top-1 within 5 m {np.mean(e[:, 0] <= 5):.2f}, best of 5 "
              f"{np.mean(e[:, 2] <= 5):.2f}, median {np.median(e[:, 0]):.2f} m / "
              f"{np.median(e[:, 1]):.2f} deg")  # fmt: skip
    assert len(e) == 60
    if collection == "first":
        assert np.mean(e[:, 0] <= 5.0) >= 0.70 and np.mean(e[:, 2] <= 5.0) >= 0.90
        assert np.median(e[:, 0]) <= 3.0 and np.median(e[:, 1]) <= 3.0
    else:
        assert np.mean(e[:, 0] <= 5.0) >= 0.40 and np.mean(e[:, 2] <= 5.0) >= 0.45
