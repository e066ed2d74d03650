"""An unreliable submodel's placements weighed against the reliably placed cameras."""

import numpy as np

from satsfm.alignment.decide import DecideConfig, PlacedCamera, Weighing, weigh_placements
from satsfm.alignment.heights import HeightConfig
from satsfm.consensus.kde import ConsensusConfig, Hypotheses, consensus
from satsfm.geo.angles import wrap_deg
from satsfm.geo.similarity import Similarity

TRUTH = Similarity.from_yaw(2.0, 30.0, np.array([50.0, 20.0]))
TWIN = Similarity.from_yaw(2.0, 210.0, np.array([-40.0, 90.0]))  # a look-alike place elsewhere, turned round
WEIGHING = Weighing(15.0, ConsensusConfig(), HeightConfig())


def _weak_submodel(rng, n=20):
    """A 20-view walk whose views 0-3 have their top-1 at the twin and views 4-6 theirs at the truth (0.5 m,
    3 deg of noise); every other hypothesis is scattered over 600 m."""
    s = np.linspace(0, 1, n)
    q = np.stack([30 * s, 5 * np.sin(3 * s)], -1)
    yaw = rng.uniform(-180, 180, n)
    en = rng.uniform(-300, 300, (n, 3, 2))
    hd = rng.uniform(-180, 180, (n, 3))
    for views, sim in ((range(4), TWIN), (range(4, 7), TRUTH)):
        for i in views:
            en[i, 0] = sim.apply(q[i : i + 1])[0] + rng.normal(0, 0.5, 2)
            hd[i, 0] = wrap_deg(sim.heading_deg(yaw[i]) + rng.normal(0, 3.0))
    stems = [f"w{i:02d}" for i in range(n)]
    return q, yaw, Hypotheses(en, hd), stems


def _cameras_at(sim, q, yaw, views, prefix):
    """Reliably placed cameras standing where ``sim`` puts ``views``, facing their way."""
    en, heading = sim.apply(q[list(views)]), sim.heading_deg(yaw[list(views)])
    return [PlacedCamera(f"{prefix}{k}", *en[k], float(heading[k])) for k in range(len(en))]


def test_a_weak_submodel_whose_best_placement_a_reliable_model_contradicts_takes_the_other():
    """The twin's placement is backed most but puts four cameras on a reliable model's, facing their way,
    with no verified pair between them: the submodel takes the other, its agreeing views within 1 m of
    where they are. With the reliable cameras' images matching its own (verified pairs), or with no
    reliable camera near, nothing decides."""
    rng = np.random.default_rng(5)
    q, yaw, hyps, stems = _weak_submodel(rng)
    alone = consensus(q, yaw, hyps)
    assert not alone.reliable and alone.similarity is not None
    assert abs(wrap_deg(alone.similarity.yaw_deg - TWIN.yaw_deg)) < 5  # the twin is backed most
    reliable = _cameras_at(TWIN, q, yaw, range(4), "r")
    weighed = weigh_placements(q, yaw, hyps, stems, reliable, set(), DecideConfig(), WEIGHING)
    print(weighed.reason, [(p.contradicted, int(p.agreeing.sum())) for p in weighed.placements])
    assert weighed.decided == 1 and weighed.placements[0].contradicted == 4
    chosen = weighed.placements[1]
    agreeing = np.flatnonzero(chosen.agreeing)
    assert set(range(4, 7)) <= set(agreeing.tolist()) and not set(range(4)) & set(agreeing.tolist())
    error_m = np.linalg.norm(chosen.similarity.apply(q[agreeing]) - TRUTH.apply(q[agreeing]), axis=1)
    assert error_m.max() <= 1.0
    assert chosen.confidence < ConsensusConfig().min_confidence  # still as weak as its backing
    matched = {frozenset((stems[i], f"r{i}")) for i in range(4)}
    weighed = weigh_placements(q, yaw, hyps, stems, reliable, matched, DecideConfig(), WEIGHING)
    assert weighed.decided is None and weighed.reason == "its best-backed placement is not contradicted"
    elsewhere = _cameras_at(TRUTH, q, yaw, range(10, 14), "r")  # the reliable model owns other ground
    assert weigh_placements(q, yaw, hyps, stems, elsewhere, set(), DecideConfig(), WEIGHING).decided is None
