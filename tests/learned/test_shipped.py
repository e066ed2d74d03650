"""The models satsfm ships (``learned.config.SHIPPED_DIR``): a retriever and a fine matcher that load as what
they are, a score calibration that holds for the default settings, and the learned backend taking them
when no weights are given."""

import dataclasses
import math

import pytest

from satsfm.crossview.calibration import read_calibration
from satsfm.crossview.config import CrossviewConfig
from satsfm.crossview.ensemble import calibration_file, check_calibration
from satsfm.crossview.pipeline import run as crossview_run
from satsfm.errors import SatsfmError
from satsfm.io.site import load_site
from satsfm.learned.backend import weights_of
from satsfm.learned.config import SHIPPED_DIR, LearnedConfig


def test_the_shipped_models_are_a_retriever_and_a_fine_matcher():
    conf = LearnedConfig()
    assert conf.shipped and conf.weights_path() == str(SHIPPED_DIR / "retrieval")
    retriever, fine = weights_of(conf.weights_path()), weights_of(conf.fine_weights_path(), "fine")
    assert (retriever.model.headings, fine.model.headings) == (16, 48)
    with pytest.raises(SatsfmError, match="holds a fine model, not a retriever"):
        weights_of(conf.fine_weights_path())
    own = LearnedConfig(weights="RUN")
    assert not own.shipped and own.fine_weights_path() is None  # a retriever of the user's own: no fine stage


def test_the_shipped_calibration_holds_for_the_default_settings_and_only_for_the_shipped_models():
    """Whoever changes a default of the classical or learned backend refits it (docs/reference.md)."""
    conf = CrossviewConfig(backend="ensemble")
    path = calibration_file(conf)
    assert path == SHIPPED_DIR / "calibration.json"
    check_calibration(read_calibration(path), conf, path)
    with pytest.raises(SatsfmError, match="needs a score calibration of these models"):
        calibration_file(dataclasses.replace(conf, learned=LearnedConfig(weights="RUN")))


def test_with_no_weights_given_the_learned_backend_refines_with_the_shipped_models(campus_walk, tmp_path):
    conf = dataclasses.replace(CrossviewConfig(), backend="learned", top_k=3)
    hyps = crossview_run(campus_walk, tmp_path / "out", conf)
    refs = load_site(campus_walk).reference_extrinsics()
    assert len(hyps.images) == 14
    best = []
    for stem, image in hyps.images.items():
        assert len(image.hypotheses) == 3 and not image.status.startswith("retrieval only")
        east, north, _ = hyps.frame.enu_from_lla(refs[stem].lat_deg, refs[stem].lon_deg, 0.0)
        best.append(min(math.dist((east, north), (h.east_m, h.north_m)) for h in image.hypotheses))
    assert sum(d <= 5.0 for d in best) >= 7  # half the views
