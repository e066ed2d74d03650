"""Score calibration: each cross-view backend's hypothesis score -> the chance that the hypothesis lies
within ``WITHIN_M`` of the camera, so that the ``ensemble`` weighs the hypotheses of different backends
on one scale.

A backend's map is fitted on labelled hypotheses (``satsfm.learned.calibrate`` makes them on posed
sites) by isotonic regression (pool adjacent violators): the probability never falls as the score
rises. Each pooled block's share of right hypotheses is smoothed by a uniform prior, ``(right + 1) /
(n + 2)``, so that a block of a few hypotheses is never certain either way, and the blocks' values are
kept non-decreasing after it. Between two blocks' mean scores the map is linear, beyond the ends flat.

A backend's scores mean more where SfM gave the image its gravity and ground than where the image was
matched by itself (its vanishing points or its own pitch search, and no SfM ground): a calibration holds
one map per backend for each of these ``CONDITIONS``, and a hypothesis takes its query's.

A map also holds how far its backend's right hypotheses lie from their cameras (``ScoreMap.spread_m``):
the ensemble hands it on as each hypothesis' stated uncertainty, so that the consensus fits a similarity
closer to the more precise backend's hypotheses (``consensus.kde``).

The file, ``CAL/calibration.json``, holds per condition and backend the blocks' mean scores and
probabilities and the spread, with the settings of the backends whose hypotheses it was fitted on (a
calibration fitted on other settings does not hold for these).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from satsfm.errors import SatsfmError
from satsfm.io.jsonfile import read_json_object, write_json

CALIBRATION_VERSION = 3
WITHIN_M = 5.0
"""A hypothesis is right when it lies within this many metres of the camera (the WRIVA-CVGL 5 m)."""
OWN_GRAVITY = "own-gravity"
"""The condition of an image matched by itself: no SfM gravity (``Query.gravity_pitch_roll_deg`` None)."""
SFM_GRAVITY = "sfm-gravity"
"""The condition of an image matched with its SfM submodel's gravity (and its ground rows where measured)."""
CONDITIONS = (OWN_GRAVITY, SFM_GRAVITY)


def condition_of(gravity_pitch_roll_deg: tuple[float, float] | None) -> str:
    """The calibration condition of a query with this gravity."""
    return OWN_GRAVITY if gravity_pitch_roll_deg is None else SFM_GRAVITY


@dataclass(frozen=True)
class ScoreMap:
    """One backend's monotone map from score to probability."""

    scores: tuple[float, ...]
    """Ascending knot scores (the pooled blocks' mean scores), the backend's units."""
    probabilities: tuple[float, ...]
    """Non-decreasing probabilities at the knots, in (0, 1)."""
    hypotheses: int
    """Labelled hypotheses it was fitted on ..."""
    right: int
    """... and how many of them were right."""
    spread_m: float = 0.0
    """The right hypotheses' 1-sigma horizontal error per axis, m: the root mean square of their distances
    from their cameras over sqrt(2) (``right_spread_m``); 0: not measured."""

    def probability(self, score: float | np.ndarray) -> np.ndarray:
        """The calibrated probability of a score (array or scalar), linear between knots, flat beyond."""
        return np.interp(np.asarray(score, float), self.scores, self.probabilities)


def right_spread_m(distance_m: np.ndarray) -> float:
    """The 1-sigma horizontal error per axis (m) of the hypotheses that lie within ``WITHIN_M`` of their
    cameras, given every hypothesis' distance ``(M,)`` (m): the root mean square of those distances over
    sqrt(2); 0 when none is right."""
    distance_m = np.asarray(distance_m, float)
    right = distance_m[distance_m <= WITHIN_M]
    return float(np.sqrt(np.mean(right**2) / 2)) if right.size else 0.0


def fit_score_map(scores: np.ndarray, right: np.ndarray, spread_m: float = 0.0) -> ScoreMap:
    """The monotone map fitted on scores ``(M,)`` and whether each hypothesis was right ``(M,)`` (module
    docstring), holding ``spread_m``; a one-line error without any labelled hypothesis."""
    scores, right = np.asarray(scores, float), np.asarray(right, bool)
    if scores.size == 0 or scores.shape != right.shape or not np.isfinite(scores).all():
        raise SatsfmError("score calibration needs one or more finite scores, each labelled right or wrong")
    order = np.argsort(scores, kind="stable")
    blocks: list[list[float]] = []  # [score sum, right count, hypotheses], pooled while a block's share falls
    for s, r in zip(scores[order], right[order], strict=True):
        blocks.append([float(s), float(r), 1.0])
        while len(blocks) > 1 and blocks[-2][1] / blocks[-2][2] >= blocks[-1][1] / blocks[-1][2]:
            last = blocks.pop()
            blocks[-1] = [a + b for a, b in zip(blocks[-1], last, strict=True)]
    knots = np.array([b[0] / b[2] for b in blocks])
    smoothed = np.maximum.accumulate(np.array([(b[1] + 1.0) / (b[2] + 2.0) for b in blocks]))
    return ScoreMap(tuple(knots.tolist()), tuple(smoothed.tolist()), int(scores.size), int(right.sum()), spread_m)


@dataclass(frozen=True)
class Calibration:
    """Each calibrated backend's score map per condition, and the settings its hypotheses were made with."""

    maps: Mapping[str, Mapping[str, ScoreMap]]
    """Per condition (``CONDITIONS``), per backend."""
    settings: Mapping[str, dict]
    """Per backend, the settings it ran with (``backends.part_settings``)."""
    sites: tuple[str, ...] = ()
    """The sites it was fitted on."""
    within_m: float = WITHIN_M

    def score_map(self, backend: str, condition: str) -> ScoreMap:
        """``backend``'s map in ``condition``; a one-line error without it."""
        maps = self.maps.get(condition, {})
        if backend not in maps:
            raise SatsfmError(f"the score calibration has no {condition} map for backend {backend!r} (it has: "
                              f"{', '.join(maps) or 'none'})")  # fmt: skip
        return maps[backend]

    def probability(self, backend: str, score: float, condition: str) -> float:
        """The probability of ``backend``'s ``score`` in ``condition``; a one-line error without its map."""
        return float(self.score_map(backend, condition).probability(score))

    def to_dict(self) -> dict:
        maps = {condition: {name: {"scores": list(m.scores), "probabilities": list(m.probabilities),
                                   "hypotheses": m.hypotheses, "right": m.right, "spread_m": m.spread_m}
                       for name, m in by_name.items()}
                for condition, by_name in self.maps.items()}  # fmt: skip
        return {"version": CALIBRATION_VERSION, "within_m": self.within_m, "sites": list(self.sites),
                "settings": dict(self.settings), "maps": maps}  # fmt: skip


def calibration_path(path: str | Path) -> Path:
    """The calibration file itself, given it or the folder ``satsfm calibrate`` wrote it in; a one-line error
    when it is not there."""
    path = Path(path)
    path = path / "calibration.json" if path.is_dir() else path
    if not path.exists():
        raise SatsfmError(f"score calibration {path} not found (satsfm calibrate --out CAL writes one)")
    return path


def write_calibration(path: str | Path, calibration: Calibration) -> Path:
    return write_json(path, calibration.to_dict())


def read_calibration(path: str | Path) -> Calibration:
    """A calibration file (or its folder); a one-line error for a missing or foreign one."""
    path = calibration_path(path)
    data = read_json_object(path)
    if data.get("version") != CALIBRATION_VERSION or not isinstance(data.get("maps"), dict):
        raise SatsfmError(f"{path}: not a satsfm score calibration of version {CALIBRATION_VERSION} (satsfm calibrate "
                          "fits one)")  # fmt: skip
    maps = {condition: {name: ScoreMap(tuple(m["scores"]), tuple(m["probabilities"]), m["hypotheses"], m["right"],
                                       m["spread_m"])
                        for name, m in by_name.items()} for condition, by_name in data["maps"].items()}  # fmt: skip
    return Calibration(maps, data["settings"], tuple(data["sites"]), data["within_m"])
