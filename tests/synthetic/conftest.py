"""Small synthetic sites shared by the synthetic tests (generated once per session)."""

import pytest

from satsfm.synthetic.config import SynthConfig
from satsfm.synthetic.generate import synthesize_site


@pytest.fixture(scope="session")
def campus_site(tmp_path_factory):
    return synthesize_site(SynthConfig(scenario="campus", n_images=10, half_extent_m=60.0, seed=3),
                           tmp_path_factory.mktemp("campus") / "synth-campus")  # fmt: skip


@pytest.fixture(scope="session")
def two_zones_site(tmp_path_factory):
    conf = SynthConfig(scenario="two-zones", n_images=20, loop_fraction=0.25, half_extent_m=134.0, seed=5)
    return synthesize_site(conf, tmp_path_factory.mktemp("two-zones") / "synth-two-zones")
