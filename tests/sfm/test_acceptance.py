"""The SfM stage's acceptance runs on full-size synthetic sites and the real Lund photos (slow)."""

from itertools import combinations
from pathlib import Path

import numpy as np
import pytest

from satsfm import sfm
from satsfm.sfm import colmap
from satsfm.sfm.pairs import PosePrior
from satsfm.sfm.retrieval import Vlad, top_k_similar
from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.generate import load_site_record, synthesize_site

from .conftest import centre_errors

pytestmark = pytest.mark.slow
LUND = Path(__file__).resolve().parents[3] / "shared" / "data" / "lund"


def _noisy_priors(record: dict, seed: int, sigma_m: float = 3.0, sigma_deg: float = 5.0) -> dict[str, PosePrior]:
    """Ground truth plus Gaussian noise: what a good cross-view stage would hand the SfM stage."""
    rng = np.random.default_rng(seed)
    priors = {}
    for stem, im in record["images"].items():
        east, north = np.asarray(im["center_grid_m"][:2]) + rng.normal(0, sigma_m, 2)
        priors[stem] = PosePrior(float(east), float(north), im["heading_grid_deg"] + rng.normal(0, sigma_deg))
    return priors


def _report(result, record) -> list[tuple[int, float, float, float]]:
    rows = []
    for sub in result.submodels:
        errors, up_deg, _ = centre_errors(sub, record)
        rows.append((len(sub.images), float(np.median(errors)), float(errors.max()), up_deg))
        print(f"  submodel {sub.id}: {len(sub.images)} images, centre error median {np.median(errors):.3f} m, "
              f"max {errors.max():.2f} m, up {up_deg:.2f} deg")  # fmt: skip
    return rows


def test_campus_loop_with_doppelgangers(tmp_path):
    site = synthesize_site(SynthConfig(scenario="campus", n_images=80, seed=0), tmp_path / "synth-campus")
    record, _ = load_site_record(site)
    print("\ncampus, pruning off:")
    plain = sfm.run(site, tmp_path / "plain", sfm.SfmConfig(doppelganger="none"))
    _report(plain, record)
    print(f"  {plain.summary['num_registered']}/80 registered, {plain.summary['timings_s']}")
    print("campus, geo pruning with priors (truth + 3 m / 5 deg noise):")
    pruned = sfm.run(site, tmp_path / "pruned", sfm.SfmConfig(), priors=_noisy_priors(record, seed=1))
    rows = _report(pruned, record)
    print(f"  {pruned.summary['num_registered']}/80 registered, counts {pruned.summary['counts']}, "
          f"{pruned.summary['timings_s']}")  # fmt: skip
    assert pruned.summary["num_registered"] >= 76
    for n, median_m, max_m, up_deg in rows:
        assert max_m < 1.0  # no two look-alike buildings glued: that leaves errors of 20 m and more
        assert median_m <= 0.10
        if n >= 10:
            assert up_deg <= 2.0


def test_two_zones_give_two_submodels(tmp_path):
    site = synthesize_site(SynthConfig(scenario="two-zones", seed=0), tmp_path / "synth-two-zones")
    record, _ = load_site_record(site)
    result = sfm.run(site, tmp_path / "out")
    print("\ntwo-zones:")
    _report(result, record)
    zones_of = [{record["images"][Path(n).stem]["zone"] for n in s.names} for s in result.submodels]
    print(f"  zones per submodel {zones_of}, {result.summary['num_registered']}/60 registered")
    assert all(len(z) == 1 for z in zones_of)  # no submodel spans both zones
    assert len(result.submodels) == 2
    assert result.summary["num_registered"] >= 54


def test_retrieval_recall_on_a_large_site(tmp_path):
    site = synthesize_site(SynthConfig(scenario="large", n_images=320, seed=0), tmp_path / "synth-large")
    record, _ = load_site_record(site)
    conf = sfm.SfmConfig()
    names = sorted(p.name for p in (site / "ground").iterdir())
    db = tmp_path / "database.db"
    colmap.extract_features(db, site / "ground", names, {}, conf)
    descriptors = colmap.read_descriptors(db)
    vlad = Vlad(conf.vlad_clusters)
    vlad.fit([descriptors[n] for n in names], np.random.default_rng(0))
    neighbours = top_k_similar(np.stack([vlad.encode(descriptors[n]) for n in names]), conf.num_neighbors)
    retrieved = {(names[i], names[j]) for i, row in enumerate(neighbours) for j in row}
    images = record["images"]

    def overlapping(a: str, b: str) -> bool:
        ia, ib = images[Path(a).stem], images[Path(b).stem]
        near = np.hypot(*np.subtract(ia["center_grid_m"][:2], ib["center_grid_m"][:2])) <= 20.0
        shared = {tuple(f) for f in ia["visible_faces"]} & {tuple(f) for f in ib["visible_faces"] if f[1] != 4}
        return near and bool(shared)

    truth = [(a, b) for a, b in combinations(names, 2) if overlapping(a, b)]
    found = [((a, b) in retrieved) or ((b, a) in retrieved) for a, b in truth]
    recall = float(np.mean(found))
    print(f"\nlarge: {len(truth)} overlapping pairs, recall of top-{conf.num_neighbors} {recall:.3f}")
    assert recall >= 0.90


@pytest.mark.skipif(not LUND.is_dir(), reason="shared/data/lund is not here")
def test_real_lund_photos_register(tmp_path):
    site = tmp_path / "lund"
    (site / "ground").mkdir(parents=True)
    for path in sorted(LUND.glob("*.jpg")):
        (site / "ground" / path.name).symlink_to(path)
    result = sfm.run(site, tmp_path / "out")
    sizes = [len(s.images) for s in result.submodels]
    print(
        f"\nlund: {result.summary['num_registered']}/29 registered in submodels {sizes}, {result.summary['timings_s']}"
    )
    assert max(sizes) >= 25
