"""The ``learned`` cross-view backend: the trained dense retriever (``satsfm.learned.model``) over the whole
search area, its best placements at least ``peak_separation_m`` apart, each worth the retriever's
probability within ``placement_radius_m`` of it; with a trained fine matcher (``fine_weights``,
``satsfm.learned.fine``) each refined within ``fine_window_m`` and ``fine_heading_window_deg`` of it, from the
start where the fine matcher's dense logit plus ``fine_retrieval_weight`` times the retriever's is highest.
The hypotheses: those poses in the placements' order, scored by the log of that probability; without a fine
matcher the retriever's placements and coarse headings, flagged ``retrieval only``.

The satellite's features and their spectra are computed once per site (before the images are sent to an
executor), the features kept in the area's cache folder (``OUT/crossview/satellite/``) for later runs and
for an executor's workers; each image's BEV uses its SfM gravity, else its vertical vanishing point (strict,
then loose), else ``pitch_deg``; its camera as the query has it, else a pinhole of ``unknown_hfov_deg``. The
confidence is the softmax probability of the placements within ``peak_separation_m`` of the top one. Nothing
here reads ``reference/``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from satsfm.crossview.backends import Query, SearchArea, localize_each
from satsfm.crossview.bev import read_bgr, undistorted
from satsfm.crossview.classical.matcher import unreadable
from satsfm.crossview.classical.view import pinhole, vertical
from satsfm.crossview.hypotheses import Hypothesis, ImageHypotheses
from satsfm.crossview.store import ImageStore
from satsfm.errors import SatsfmError
from satsfm.executor import Executor
from satsfm.geo.angles import angle_diff_deg
from satsfm.io.jsonfile import read_json_object
from satsfm.learned.config import LearnedConfig, RefineConfig, RetrievalModelConfig
from satsfm.learned.data import EnuImage, bev_of, enu_image
from satsfm.settings import from_mapping

log = logging.getLogger(__name__)

NAME = "learned"


def require_torch() -> None:
    """A one-line error naming the extra when PyTorch (or the retriever's other needs) is not installed."""
    try:
        import safetensors  # noqa: F401
        import torch  # noqa: F401
    except ImportError:
        raise SatsfmError("the learned backend needs PyTorch: pip install 'satsfm[learned]'") from None


@dataclass(frozen=True)
class Trained:
    """A training run's model (``satsfm train retrieval|fine``): its weights file and settings."""

    model_name: str
    weights: Path
    model: RetrievalModelConfig
    """The dense stage's settings (the retriever's, or the fine matcher's first stage)."""
    refine: RefineConfig
    """The fine matcher's refinement (unused by the retriever)."""

    @cached_property
    def sha1(self) -> str:
        """The weights file's digest: what a run records them by (retrained weights in the same folder are
        another model)."""
        return hashlib.sha1(self.weights.read_bytes()).hexdigest()

    def load(self, conf: LearnedConfig) -> Any:
        """The network, in evaluation mode on ``conf.device``, torch held to ``conf.threads``."""
        import torch
        from safetensors.torch import load_file

        from satsfm.learned.fine import FineMatcher
        from satsfm.learned.model import Retriever

        torch.set_num_threads(conf.threads)
        dense = dataclasses.replace(self.model, pretrained=False)  # its weights come next
        network = Retriever(dense) if self.model_name == "retrieval" else FineMatcher(dense, self.refine)
        network.load_state_dict(load_file(self.weights, device=conf.device))
        return network.to(conf.device).eval()


def weights_of(path: str | Path, model_name: str = "retrieval") -> Trained:
    """The model of a training run folder (or of its ``model.safetensors``) of the model named; a one-line
    error for a run of the other model."""
    what = "retriever" if model_name == "retrieval" else "fine matcher"
    path = Path(path)
    run = path if path.is_dir() else path.parent
    weights = run / "model.safetensors" if path.is_dir() else path
    if not weights.is_file() or not (run / "config.json").is_file():
        raise SatsfmError(f"no trained {what} at {path} (needs model.safetensors and config.json)")
    record = read_json_object(run / "config.json")
    trained = record.get("model_name", "retrieval")
    if trained != model_name:
        raise SatsfmError(f"{path} holds a {trained} model, not a {what} (satsfm train {model_name})")
    train = record.get("train", {})
    model = from_mapping(RetrievalModelConfig, train.get("model", {}), "model")
    return Trained(model_name, weights, model, from_mapping(RefineConfig, train.get("refine", {}), "refine"))


def dense_of(network: Any) -> Any:
    """The network's dense stage (a ``Retriever``): the retriever itself, or the fine matcher's first."""
    from satsfm.learned.fine import FineMatcher

    return network.dense if isinstance(network, FineMatcher) else network


@dataclass(frozen=True)
class Embedded:
    """A site's satellite as one model sees it: the ENU image, its features ``(1, D, H, W)`` and their
    spectra (``model.SatelliteSpectra``), and which feature pixels lie on a raster ``(H, W)``."""

    site: str
    image: EnuImage
    features: Any
    spectra: Any
    on_raster: np.ndarray


def embed(network: Any, trained: Trained, area: SearchArea, device: str) -> Embedded:
    """The area's satellite as the network sees it. With ``area.cache_dir`` its features are taken from there
    when an earlier run kept them for the same weights and satellite pixels, and kept there otherwise."""
    import torch
    from safetensors.torch import load_file, save_file

    from satsfm.learned.model import SatelliteSpectra, template_radius

    image = enu_image(area, trained.model.resolution_m)
    name = f"{trained.model_name}-{_digest(trained, image)}.safetensors"
    cached = None if area.cache_dir is None else area.cache_dir / name
    if cached is not None and cached.is_file():
        features = load_file(cached, device=device)["features"]
    else:
        with torch.no_grad():
            rgb = torch.from_numpy(image.rgb).permute(2, 0, 1)[None].to(device)
            features = dense_of(network).satellite_encoder(rgb)
        if cached is not None:  # written whole, then renamed: a reader never sees half a file
            cached.parent.mkdir(parents=True, exist_ok=True)
            partial = cached.with_name(f"{cached.name}.{os.getpid()}.partial")
            save_file({"features": features.contiguous().cpu()}, partial)
            os.replace(partial, cached)
    with torch.no_grad():
        spectra = SatelliteSpectra.of(features, template_radius(trained.model))
    h, w = features.shape[2:]
    on_raster = cv2.resize(image.valid[: 4 * h, : 4 * w].astype(np.float32), (w, h),
                           interpolation=cv2.INTER_AREA) > 0.5  # fmt: skip
    return Embedded(str(area.site_root), image, features, spectra, on_raster)


def _digest(trained: Trained, image: EnuImage) -> str:
    """What a model's satellite features depend on: its weights and settings, and the ENU image's pixels and
    grid (16 hex digits)."""
    digest = hashlib.sha1(trained.sha1.encode() + json.dumps(asdict(trained.model), sort_keys=True).encode())
    digest.update(json.dumps([image.rgb.shape, image.east_min_m, image.north_max_m, image.resolution_m]).encode())
    digest.update(np.ascontiguousarray(image.rgb).tobytes())
    return digest.hexdigest()[:16]


@dataclass(frozen=True)
class View:
    """A query's image undistorted (BGR ``(H, W, 3)``), its pinhole ``K``, its pitch and roll (deg) and
    what was assumed to get them."""

    image: np.ndarray
    K: np.ndarray
    pitch_deg: float
    roll_deg: float
    notes: tuple[str, ...]


def query_view(query: Query, conf: LearnedConfig, seed: int) -> View | None:
    """The query's view: its camera as the query has it, else a pinhole of ``unknown_hfov_deg``; its SfM
    gravity, else its vertical vanishing point (strict, then ``loose_vanishing_*``), else ``pitch_deg``; None
    when it cannot be read."""
    image = read_bgr(query.image_path)
    if image is None:
        return None
    notes = []
    if query.intrinsics is None:
        height, width = image.shape[:2]
        K = pinhole(width, height, conf.unknown_hfov_deg)
        notes.append(f"no intrinsics: hfov {conf.unknown_hfov_deg:g} deg assumed")
    else:
        image, K = undistorted(image, query.intrinsics)
    if query.gravity_pitch_roll_deg is not None:
        pitch, roll = query.gravity_pitch_roll_deg
    elif (up := vertical(image, K, seed, ({}, conf.loose_vanishing_search))) is not None:
        pitch, roll, search = up
        loose = f"{conf.loose_vanishing_min_inliers}+ segments within {conf.loose_vanishing_max_error_deg:g} deg"
        how = "the vertical vanishing point" if search == 0 else f"a loose vertical vanishing point ({loose})"
        notes.append(f"pitch {pitch:.1f} deg, roll {roll:.1f} deg from {how}")
    else:
        pitch, roll = conf.pitch_deg, 0.0
        notes.append(f"pitch {pitch:g} deg assumed (no SfM gravity, no vertical vanishing point)")
    return View(image, K, pitch, roll, tuple(notes))


def bev_features(network: Any, trained: Trained, view: View, device: str) -> Any:
    """The view's BEV features with their ground channel (``Retriever.bev_features``) ``(1, D + 1, h, w)``."""
    import torch

    model = trained.model
    bev, valid = bev_of(view.image, view.K, view.pitch_deg, view.roll_deg, model.camera_height_m, model)
    with torch.no_grad():
        rgb = torch.from_numpy(bev).permute(2, 0, 1)[None].to(device)
        return dense_of(network).bev_features(rgb, torch.from_numpy(valid)[None].to(device))


def feature_enu_m(image: EnuImage, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """East and north (m) of the centres of a feature map's pixels ``shape`` on an ENU image (4 image pixels
    a feature pixel), ``(H, W)`` each."""
    rows, cols = np.indices(shape)
    step = 4
    east = image.east_min_m + (cols * step + step / 2) * image.resolution_m
    north = image.north_max_m - (rows * step + step / 2) * image.resolution_m
    return east, north


def logits_on(logits: np.ndarray, source: Embedded, target: Embedded, headings: int) -> np.ndarray:
    """A model's logits ``(h, H, W)`` on ``source``'s feature grid, at another model's ``headings`` (360 /
    ``headings`` apart; linear between the nearest two of the ``h``, around the circle) and feature pixels
    (``target``'s grid: each its nearest on ``source``'s), ``(headings, H', W')``."""
    coarse = logits.shape[0]
    at = np.arange(headings) * coarse / headings
    below = np.floor(at).astype(int)
    after = (at - below).astype(logits.dtype)[:, None, None]
    turned = (1.0 - after) * logits[below % coarse] + after * logits[(below + 1) % coarse]
    east, north = feature_enu_m(target.image, target.on_raster.shape)
    image = source.image  # feature pixel j's centre is image pixel 4 j + 1.5
    cols = np.rint(((east - image.east_min_m) / image.resolution_m - 2.0) / 4.0).astype(int)
    rows = np.rint(((image.north_max_m - north) / image.resolution_m - 2.0) / 4.0).astype(int)
    height, width = logits.shape[1:]
    return turned[:, rows.clip(0, height - 1), cols.clip(0, width - 1)]


def placements(logits: np.ndarray, embedded: Embedded, count: int,
               conf: LearnedConfig) -> tuple[list[tuple[float, float, float, float]], float]:  # fmt: skip
    """The best ``count`` placements ``peak_separation_m`` apart of a retriever's logits ``(headings, H, W)``
    on ``embedded``'s feature grid, over its pixels on a raster, by their worth (the log of the probability
    within ``placement_radius_m``: the softmax over the raster's placements, headings summed), each at the
    highest logit within that radius of where its worth is: east, north (m), the heading there (deg) and the
    worth, best first; and the confidence of the first: the probability of the placements within
    ``peak_separation_m`` of it."""
    headings, on_raster = logits.shape[0], embedded.on_raster
    best, best_heading = logits.max(axis=0), logits.argmax(axis=0)
    log_sum = best + np.log(np.exp(logits - best).sum(axis=0))
    probability = np.where(on_raster, np.exp(log_sum - log_sum[on_raster].max()), 0.0)
    probability /= probability.sum()
    east, north = feature_enu_m(embedded.image, best.shape)
    radius_px = conf.placement_radius_m / (4 * embedded.image.resolution_m)
    offsets = np.arange(-math.floor(radius_px), math.floor(radius_px) + 1)
    disc = (np.hypot(*np.meshgrid(offsets, offsets)) <= radius_px).astype(np.float32)
    mass = cv2.filter2D(probability.astype(np.float32), -1, disc, borderType=cv2.BORDER_CONSTANT)
    worth = np.where(on_raster, np.log(np.maximum(mass, np.finfo(np.float32).tiny)), -np.inf)
    free = on_raster.copy()
    found: list[tuple[float, float, float, float]] = []
    confidence = 0.0
    while len(found) < count and free.any():
        i, j = np.unravel_index(int(np.argmax(np.where(free, worth, -np.inf))), best.shape)
        about = free & (np.hypot(east - east[i, j], north - north[i, j]) <= conf.placement_radius_m)
        k, m = np.unravel_index(int(np.argmax(np.where(about, best, -np.inf))), best.shape)
        near = np.hypot(east - east[k, m], north - north[k, m]) < conf.peak_separation_m
        if not found:
            confidence = float(probability[near].sum())
        found.append((float(east[k, m]), float(north[k, m]), float(best_heading[k, m]) * 360.0 / headings,
                      float(worth[i, j])))  # fmt: skip
        free &= ~near
    return found, confidence


def fine_poses(fine: Any, embedded: Embedded, features: Any, allowed: np.ndarray,
               prior: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The fine matcher's poses for BEV features ``(1, D + 1, h, w)``, one per search window ``allowed``
    ``(N, headings, H, W)`` (bool), each started at the best there of its dense logits plus ``prior``
    ``(headings, H, W)``: the refined poses and their starts, east, north and heading (m, m, deg) ``(N, 3)``
    each."""
    import torch

    with torch.no_grad():
        dense = fine.dense_logits(features, embedded.spectra)
        logits = dense + torch.from_numpy(prior).to(dense)[None]
        start, pose = fine.match(logits, torch.from_numpy(allowed).to(logits.device), features, embedded.features)

    def enu(poses: Any) -> np.ndarray:
        poses = poses.cpu().numpy()
        at = [embedded.image.enu_from_px(4 * col + 1.5, 4 * row + 1.5) for col, row in poses[:, :2]]
        return np.column_stack([np.array(at).reshape(-1, 2), poses[:, 2] % 360.0])

    return enu(pose), enu(start)


class LearnedBackend:
    name = NAME
    simulation = False
    searches_pitch = False

    def __init__(self, top_k: int, seed: int, conf: LearnedConfig) -> None:
        if top_k < 1:
            raise SatsfmError("learned backend: needs top_k >= 1")
        require_torch()
        self.top_k, self.seed, self.conf = top_k, seed, conf
        self.trained = {"retrieval": weights_of(conf.weights_path())}
        fine = conf.fine_weights_path()
        if fine is not None:
            self.trained["fine"] = weights_of(fine, "fine")
        if conf.weights is None:
            log.info("learned backend: satsfm's shipped models, trained on generated sites only (for photos of "
                     "real places, train on posed sites of your own: satsfm train)")  # fmt: skip
        self._networks: dict[str, Any] = {}
        self._embedded: dict[str, Embedded] = {}

    def __getstate__(self) -> dict:  # the networks and the embedded satellite are rebuilt where the backend is sent
        return {**self.__dict__, "_networks": {}, "_embedded": {}}

    def network(self, model_name: str = "retrieval") -> Any:
        """The retriever, or the fine matcher, loaded once per process."""
        if model_name not in self._networks:
            self._networks[model_name] = self.trained[model_name].load(self.conf)
        return self._networks[model_name]

    def satellite(self, area: SearchArea, model_name: str = "retrieval") -> Embedded:
        """The area as the retriever (or the fine matcher) sees it, computed once per site."""
        held = self._embedded.get(model_name)
        if held is None or held.site != str(area.site_root):
            held = embed(self.network(model_name), self.trained[model_name], area, self.conf.device)
            self._embedded[model_name] = held
        return held

    def localize_all(self, queries: Sequence[Query], area: SearchArea, store: ImageStore | None = None,
                     executor: Executor | None = None) -> dict[str, ImageHypotheses]:  # fmt: skip
        for model_name in self.trained:
            self.satellite(area, model_name)
        return localize_each(self, queries, area, store, executor)

    def localize(self, query: Query, area: SearchArea) -> ImageHypotheses:
        view = query_view(query, self.conf, self.seed)
        if view is None:
            return unreadable(query.stem, area)
        logits = self.retrieval_logits(view, area)
        found, confidence = placements(logits, self.satellite(area), self.top_k, self.conf)
        hyps = [area.hypothesis(e, n, t, worth, NAME) for e, n, t, worth in found]
        notes = list(view.notes)
        if "fine" in self.trained:
            hyps = self.refined(hyps, view, area, logits)
        else:
            notes.insert(0, "retrieval only (no fine matcher)")
        return ImageHypotheses(query.stem, tuple(hyps), view.pitch_deg, "; ".join(notes), confidence)

    def retrieval_logits(self, view: View, area: SearchArea) -> np.ndarray:
        """The retriever's logit of every placement and heading of the view on the area's satellite
        ``(headings, H, W)`` (its feature grid, ``feature_enu_m``)."""
        import torch

        retriever, embedded = self.network(), self.satellite(area)
        features = bev_features(retriever, self.trained["retrieval"], view, self.conf.device)
        with torch.no_grad():
            templates, counts = retriever.heading_templates(features)
            return retriever.scores(embedded.spectra, templates, counts)[0].cpu().numpy()

    def refined(self, hyps: Sequence[Hypothesis], view: View, area: SearchArea,
                logits: np.ndarray) -> list[Hypothesis]:  # fmt: skip
        """Placements refined by the fine matcher, each within ``fine_window_m`` and ``fine_heading_window_deg``
        of it, from the start where its dense logit plus ``fine_retrieval_weight`` times the retriever's
        ``logits`` (``(headings, H, W)``, on the retriever's grid) is highest (that start itself, where the
        refinement would leave the window); each keeps its placement's score, in their order."""
        fine, embedded = self.network("fine"), self.satellite(area, "fine")
        features = bev_features(fine, self.trained["fine"], view, self.conf.device)
        headings = self.trained["fine"].model.headings
        prior = self.conf.fine_retrieval_weight * logits_on(logits, self.satellite(area), embedded, headings)
        east, north = feature_enu_m(embedded.image, embedded.on_raster.shape)
        heading_deg = np.arange(headings) * 360.0 / headings
        allowed = np.zeros((len(hyps), headings, *embedded.on_raster.shape), bool)
        for k, h in enumerate(hyps):
            near = (np.hypot(east - h.east_m, north - h.north_m) <= self.conf.fine_window_m) & embedded.on_raster
            turn = np.abs(angle_diff_deg(heading_deg, h.heading_deg or 0.0)) <= self.conf.fine_heading_window_deg
            allowed[k] = near[None] & turn[:, None, None]
        poses, starts = fine_poses(fine, embedded, features, allowed, prior)
        refined = []
        for pose, start, h in zip(poses, starts, hyps, strict=True):
            inside = (
                math.dist(pose[:2], (h.east_m, h.north_m)) <= self.conf.fine_window_m
                and abs(angle_diff_deg(pose[2], h.heading_deg or 0.0)) <= self.conf.fine_heading_window_deg
            )
            e, n, t = pose if inside else start  # a refinement that left its window is not trusted
            refined.append(area.hypothesis(float(e), float(n), float(t), h.score, NAME))
        return refined
