"""Which submodels hand their gravity (pitch, roll) to the cross-view matcher."""

from pathlib import Path

import numpy as np

from satsfm.sfm.submodel import LevelledImage, Submodel, gravity_pitch_roll_deg, has_trusted_up


def _submodel(sid: int, names: list[str], tilt_deg: float) -> Submodel:
    images = tuple(LevelledImage(f"{n}.jpg", (float(i), 0.0), 0.0, 90.0, tilt_deg, -tilt_deg, 0.5)
                   for i, n in enumerate(names))  # fmt: skip
    return Submodel(sid, Path(str(sid)), np.array([0.0, 0.0, 1.0]), np.eye(3), images, 100, 0.5)


def test_gravity_comes_from_upright_submodels_only_and_the_first_holding_an_image():
    upright = _submodel(0, ["a", "b", "c"], tilt_deg=6.0)
    second = _submodel(1, ["c", "d"], tilt_deg=4.0)  # "c" keeps the larger model's gravity
    bent = _submodel(2, ["e", "f", "g"], tilt_deg=12.5)  # cameras far off their model's up: not trusted
    gravity = gravity_pitch_roll_deg([upright, second, bent])
    assert set(gravity) == {"a", "b", "c", "d"}
    assert gravity["c"] == (-6.0, 0.5) and gravity["d"] == (-4.0, 0.5)
    assert has_trusted_up(bent, max_median_tilt_deg=15.0) and not has_trusted_up(bent)
    assert not has_trusted_up(_submodel(3, [], tilt_deg=0.0))
