"""The ``learned`` cross-view backend: the trained dense retriever (``satsfm.learned.model``) over the whole
search area, its best placements at least ``peak_separation_m`` apart as the hypotheses (position, the
coarse heading, the logit as score), flagged ``retrieval only`` until a fine matcher refines them.

The satellite's features and their spectra are computed once per site (before the images are sent to an
executor); each image's BEV uses its SfM gravity, else its vertical vanishing point, else ``pitch_deg``;
its camera as the query has it, else a pinhole of ``unknown_hfov_deg``. The confidence is the softmax
probability of the placements within ``peak_separation_m`` of the top one. Nothing here reads
``reference/``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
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
from satsfm.io.jsonfile import read_json_object
from satsfm.learned.config import LearnedConfig, RetrievalModelConfig
from satsfm.learned.data import EnuImage, bev_of, enu_image
from satsfm.settings import from_mapping

NAME = "learned"


def require_torch() -> None:
    """A one-line error naming the extra when PyTorch (or the retriever's other needs) is not installed."""
    try:
        import safetensors  # noqa: F401
        import torch  # noqa: F401
    except ImportError:
        raise SatsfmError("the learned backend needs PyTorch: pip install 'satsfm[learned]'") from None


def weights_of(path: str | Path | None) -> tuple[Path, RetrievalModelConfig]:
    """The weights file and model settings of a training run folder (or of its ``model.safetensors``)."""
    if path is None:
        raise SatsfmError("the learned backend needs trained weights: --weights RUN (satsfm train retrieval)")
    path = Path(path)
    run = path if path.is_dir() else path.parent
    weights = run / "model.safetensors" if path.is_dir() else path
    if not weights.is_file() or not (run / "config.json").is_file():
        raise SatsfmError(f"no trained retriever at {path} (needs model.safetensors and config.json)")
    record = read_json_object(run / "config.json")
    model = from_mapping(RetrievalModelConfig, record.get("train", {}).get("model", {}), "model")
    return weights, model


class LearnedBackend:
    name = NAME
    simulation = False

    def __init__(self, top_k: int, seed: int, conf: LearnedConfig) -> None:
        if top_k < 1:
            raise SatsfmError("learned backend: needs top_k >= 1")
        require_torch()
        self.top_k, self.seed, self.conf = top_k, seed, conf
        self.weights, self.model_conf = weights_of(conf.weights)
        self._model: Any = None
        self._satellite: tuple[str, EnuImage, Any, np.ndarray] | None = None
        """site, its ENU image, its features' spectra (``model.SatelliteSpectra``) and the feature pixels on
        a raster ``(H, W)``"""

    def __getstate__(self) -> dict:  # the network is rebuilt where the backend is sent
        return {**self.__dict__, "_model": None}

    def model(self):
        if self._model is None:
            import torch
            from safetensors.torch import load_file

            from satsfm.learned.model import Retriever

            torch.set_num_threads(self.conf.threads)
            model = Retriever(dataclasses.replace(self.model_conf, pretrained=False))  # its weights come next
            model.load_state_dict(load_file(self.weights, device=self.conf.device))
            self._model = model.to(self.conf.device).eval()
        return self._model

    def satellite(self, area: SearchArea) -> tuple[EnuImage, Any, np.ndarray]:
        """The area's ENU satellite image, its features' spectra (``model.SatelliteSpectra``) and which
        feature pixels lie on a raster ``(H, W)``, computed once per site."""
        key = str(area.site_root)
        if self._satellite is None or self._satellite[0] != key:
            import torch

            from satsfm.learned.model import SatelliteSpectra, template_radius

            image = enu_image(area, self.model_conf.resolution_m)
            with torch.no_grad():
                rgb = torch.from_numpy(image.rgb).permute(2, 0, 1)[None].to(self.conf.device)
                features = self.model().satellite_encoder(rgb)
                spectra = SatelliteSpectra.of(features, template_radius(self.model_conf))
            h, w = features.shape[2:]
            on_raster = cv2.resize(image.valid[: 4 * h, : 4 * w].astype(np.float32), (w, h),
                                   interpolation=cv2.INTER_AREA) > 0.5  # fmt: skip
            self._satellite = (key, image, spectra, on_raster)
        return self._satellite[1:]

    def localize_all(self, queries: Sequence[Query], area: SearchArea, store: ImageStore | None = None,
                     executor: Executor | None = None) -> dict[str, ImageHypotheses]:  # fmt: skip
        self.satellite(area)
        return localize_each(self, queries, area, store, executor)

    def localize(self, query: Query, area: SearchArea) -> ImageHypotheses:
        import torch

        image = read_bgr(query.image_path)
        if image is None:
            return unreadable(query.stem, area)
        notes = ["retrieval only (no fine matcher yet)"]
        k = query.intrinsics
        if k is None:
            height, width = image.shape[:2]
            K = pinhole(width, height, self.conf.unknown_hfov_deg)
            notes.append(f"no intrinsics: hfov {self.conf.unknown_hfov_deg:g} deg assumed")
        else:
            image, K = undistorted(image, k)
        if query.gravity_pitch_roll_deg is not None:
            pitch, roll = query.gravity_pitch_roll_deg
        elif (up := vertical(image, K, self.seed)) is not None:
            pitch, roll = up
            notes.append(f"pitch {pitch:.1f} deg, roll {roll:.1f} deg from the vertical vanishing point")
        else:
            pitch, roll = self.conf.pitch_deg, 0.0
            notes.append(f"pitch {pitch:g} deg assumed (no SfM gravity, no vertical vanishing point)")
        bev, valid = bev_of(image, K, pitch, roll, self.model_conf.camera_height_m, self.model_conf)
        satellite, spectra, on_raster = self.satellite(area)
        model = self.model()
        with torch.no_grad():
            bev_rgb = torch.from_numpy(bev).permute(2, 0, 1)[None].to(self.conf.device)
            templates, counts = model.templates(bev_rgb, torch.from_numpy(valid)[None].to(self.conf.device))
            logits = model.scores(spectra, templates, counts)[0].cpu().numpy()
        return self._hypotheses(query.stem, logits, on_raster, satellite, area, pitch, notes)

    def _hypotheses(self, stem: str, logits: np.ndarray, on_raster: np.ndarray, satellite: EnuImage,
                    area: SearchArea, pitch_deg: float, notes: list[str]) -> ImageHypotheses:  # fmt: skip
        """The best placements ``peak_separation_m`` apart of logits ``(headings, H, W)``, over the
        feature pixels ``on_raster`` ``(H, W)``."""
        headings = logits.shape[0]
        best, best_heading = logits.max(axis=0), logits.argmax(axis=0)
        # each placement's probability, its headings summed, of the softmax over the placements on the raster
        log_sum = best + np.log(np.exp(logits - best).sum(axis=0))
        probability = np.where(on_raster, np.exp(log_sum - log_sum[on_raster].max()), 0.0)
        probability /= probability.sum()
        rows, cols = np.indices(best.shape)
        step = 4  # image pixels per feature pixel
        east = satellite.east_min_m + (cols * step + step / 2) * satellite.resolution_m
        north = satellite.north_max_m - (rows * step + step / 2) * satellite.resolution_m
        free = on_raster.copy()
        hyps: list[Hypothesis] = []
        confidence = 0.0
        while len(hyps) < self.top_k and free.any():
            i, j = np.unravel_index(int(np.argmax(np.where(free, best, -np.inf))), best.shape)
            near = np.hypot(east - east[i, j], north - north[i, j]) < self.conf.peak_separation_m
            if not hyps:
                confidence = float(probability[near].sum())
            hyps.append(area.hypothesis(float(east[i, j]), float(north[i, j]), float(best_heading[i, j]) * 360.0 /
                                        headings, float(best[i, j]), NAME))  # fmt: skip
            free &= ~near
        return ImageHypotheses(stem, tuple(hyps), pitch_deg, "; ".join(notes), confidence)
