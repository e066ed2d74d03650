"""``satsfm train retrieval|fine``: the dense retriever (``satsfm.learned.model``) or the fine matcher
(``satsfm.learned.fine``) trained on posed sites (their ``reference/`` the labels).

Writes into the run folder ``RUN/``: ``config.json`` (which model, the resolved settings and the sites of
each split), ``model.safetensors`` (the weights after the last finished epoch), ``checkpoint.pt`` (those
weights, the optimizer, the schedule and the epoch, for ``--resume``; each file written whole or not at
all), ``metrics.csv`` (per epoch: training loss, validation loss and the share of validation samples whose
best placement lies within 5 m and 22.5 deg of the truth; for the fine matcher also the median position and
heading error of its refined poses, started from its dense stage's best in the crop) and ``curves.png``.
Validation holds whole sites.
Every random choice is keyed by the seed, the epoch and the step, so a resumed run ends with the weights
of an uninterrupted one, and the same seed gives the same weights on CPU.
"""

from __future__ import annotations

import csv
import functools
import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from tqdm import tqdm

from satsfm.errors import SatsfmError
from satsfm.geo.angles import angle_diff_deg
from satsfm.io.atomic import write_whole
from satsfm.io.jsonfile import read_json_object, write_json
from satsfm.learned.config import MODELS, TrainConfig
from satsfm.learned.fine import FineMatcher, refine_loss
from satsfm.learned.model import Retriever, SatelliteSpectra, best_placement, nll_loss, template_radius
from satsfm.learned.samples import Sample, TrainingSite

log = logging.getLogger(__name__)

METRICS = ("epoch", "steps", "train_loss", "val_loss", "val_within_5m", "val_median_m", "val_median_deg", "lr",
           "seconds")  # fmt: skip
WEIGHTS = "model.safetensors"


def batch_tensors(samples: Sequence[Sample], device: str) -> dict[str, torch.Tensor]:
    """Samples stacked as the model's inputs (channels first) and targets."""

    def stack(name: str) -> torch.Tensor:
        return torch.from_numpy(np.stack([getattr(s, name) for s in samples])).to(device)

    return {
        "bev": stack("bev").permute(0, 3, 1, 2), "bev_valid": stack("bev_valid"),
        "satellite": stack("satellite").permute(0, 3, 1, 2), "satellite_valid": stack("satellite_valid"),
        **{k: torch.tensor([getattr(s, k) for s in samples], dtype=torch.float32, device=device)
           for k in ("col_feature", "row_feature", "heading_deg")},
    }  # fmt: skip


def build(model_name: str, conf: TrainConfig) -> Retriever | FineMatcher:
    """A new network of the model named (one of ``MODELS``)."""
    return Retriever(conf.model) if model_name == "retrieval" else FineMatcher(conf.model, conf.refine)


def start_poses(batch: dict[str, torch.Tensor], conf: TrainConfig, rng: np.random.Generator) -> torch.Tensor:
    """Where the fine matcher's refinement starts in training: the truth ``(col, row, heading_deg)`` jittered
    by ``refine.start_jitter_m`` and ``refine.start_jitter_deg`` (uniform), ``(B, 3)``."""
    n = len(batch["col_feature"])
    reach_m = conf.refine.start_jitter_m
    shift = rng.uniform(-reach_m, reach_m, (n, 2)) / conf.model.feature_resolution_m
    turn = rng.uniform(-conf.refine.start_jitter_deg, conf.refine.start_jitter_deg, n)
    jitter = torch.from_numpy(np.column_stack([shift, turn])).float().to(batch["col_feature"].device)
    return torch.stack([batch["col_feature"], batch["row_feature"], batch["heading_deg"]], -1) + jitter


def loss_of(model: Retriever | FineMatcher, batch: dict[str, torch.Tensor],
            conf: TrainConfig) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """The batch's loss (the dense NLL; the fine matcher adds its refinement's from ``batch["start"]``) and
    the dense logits."""
    if isinstance(model, FineMatcher):
        logits, trajectory = model(batch["bev"], batch["bev_valid"], batch["satellite"], batch["start"])
    else:
        logits, trajectory = model(batch["bev"], batch["bev_valid"], batch["satellite"]), []
    loss = nll_loss(logits, batch["satellite_valid"], batch["col_feature"], batch["row_feature"], batch["heading_deg"])
    if trajectory:
        loss = loss + conf.refine.weight * refine_loss(trajectory, batch["col_feature"], batch["row_feature"],
                                                       batch["heading_deg"], conf.refine,
                                                       conf.model.feature_resolution_m)  # fmt: skip
    return loss, logits


def within(logits: torch.Tensor, batch: dict[str, torch.Tensor], resolution_m: float, metres: float = 5.0,
           degrees: float = 22.5) -> np.ndarray:  # fmt: skip
    """Per sample: whether the best placement lies within ``metres`` and ``degrees`` of the truth."""
    heading_index, row, col = best_placement(logits)
    headings = logits.shape[1]
    dist = np.hypot(col - batch["col_feature"].cpu().numpy(), row - batch["row_feature"].cpu().numpy()) * resolution_m
    turn = (heading_index * 360.0 / headings - batch["heading_deg"].cpu().numpy() + 180.0) % 360.0 - 180.0
    return (dist <= metres) & (np.abs(turn) <= degrees)


def split_sites(sites: Sequence[TrainingSite], conf: TrainConfig) -> tuple[list[TrainingSite], list[TrainingSite]]:
    """Training and validation sites: a seeded draw of ``val_fraction`` of whole sites (at least one)."""
    if len(sites) < 2:
        raise SatsfmError("training needs at least 2 sites (one or more is kept for validation)")
    order = np.random.default_rng([conf.seed, 0]).permutation(len(sites))
    n_val = min(len(sites) - 1, max(1, round(conf.val_fraction * len(sites))))
    val = {int(i) for i in order[:n_val]}
    return [s for k, s in enumerate(sites) if k not in val], [s for k, s in enumerate(sites) if k in val]


def _check_device(device: str) -> None:
    if device not in ("cpu", "cuda"):
        raise SatsfmError(f"unknown device {device!r} (cpu or cuda)")
    if device == "cuda" and not torch.cuda.is_available():
        raise SatsfmError("--device cuda asked for, but torch sees no CUDA device")


def _lr_factor(step: int, total: int) -> float:
    """Cosine from 1 to 0.01 over the run."""
    return 0.01 + 0.99 * 0.5 * (1.0 + math.cos(math.pi * min(step, total) / max(total, 1)))


def train(model_name: str, site_dirs: Sequence[str | Path], out: str | Path, conf: TrainConfig,
          resume: bool = False) -> Path:  # fmt: skip
    """Train the model named (``MODELS``), or with ``resume`` go on training it, into ``out``; returns the
    weights' path."""
    if model_name not in MODELS:
        raise SatsfmError(f"unknown model {model_name!r} (known: {', '.join(MODELS)})")
    _check_device(conf.device)
    torch.set_num_threads(conf.threads)
    out = Path(out)
    sites = [TrainingSite(d, conf.model, conf.max_images_per_site) for d in site_dirs]
    train_sites, val_sites = split_sites(sites, conf)
    record = {"model_name": model_name, "train": asdict(conf),
              "train_sites": [str(s.area.site_root) for s in train_sites],
              "val_sites": [str(s.area.site_root) for s in val_sites]}  # fmt: skip
    record = json.loads(json.dumps(record))
    checkpoint = out / "checkpoint.pt"
    if resume:
        if not checkpoint.exists():
            raise SatsfmError(f"nothing to resume in {out} (no checkpoint.pt)")
        if read_json_object(out / "config.json") != record:
            raise SatsfmError(f"{out} was trained with other settings or sites: resume with the same ones")
    elif (out / "config.json").exists():
        raise SatsfmError(f"{out} holds a training run already: --resume it or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "config.json", record)

    torch.manual_seed(conf.seed)
    model = build(model_name, conf).to(conf.device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=conf.lr, weight_decay=conf.weight_decay)
    items = [(k, i) for k, s in enumerate(train_sites) for i in range(len(s.images))]
    steps_per_epoch = max(1, len(items) // conf.batch_size)
    total = steps_per_epoch * conf.epochs
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: _lr_factor(step, total))
    first_epoch = 0
    if resume:
        state = torch.load(checkpoint, map_location=conf.device, weights_only=True)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["schedule"])
        first_epoch = int(state["epoch"]) + 1
        log.info("train: resuming %s after epoch %d of %d", out, first_epoch, conf.epochs)

    val_rng = np.random.default_rng([conf.seed, 1])
    val_samples = [s.sample(i, conf, val_rng) for s in val_sites for i in range(len(s.images))]
    log.info("train: %d training images in %d sites, %d validation images in %d sites, %d steps of %d",
             len(items), len(train_sites), len(val_samples), len(val_sites), total, conf.batch_size)  # fmt: skip
    for epoch in range(first_epoch, conf.epochs):
        started = time.perf_counter()
        model.train()
        torch.manual_seed(conf.seed * 100_003 + epoch)
        order = np.random.default_rng([conf.seed, 2, epoch]).permutation(len(items))
        losses = []
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{conf.epochs}", leave=False, disable=None)
        for step in bar:
            rng = np.random.default_rng([conf.seed, 3, epoch, step])
            chosen = order[step * conf.batch_size : (step + 1) * conf.batch_size]
            samples = [train_sites[items[c][0]].sample(items[c][1], conf, rng) for c in chosen]
            batch = batch_tensors(samples, conf.device)
            if isinstance(model, FineMatcher):
                batch["start"] = start_poses(batch, conf, rng)
            loss, _ = loss_of(model, batch, conf)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            losses.append(loss.item())
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}")
        scores = evaluate(model, val_samples, conf, np.random.default_rng([conf.seed, 4]))
        row = {"epoch": epoch + 1, "steps": (epoch + 1) * steps_per_epoch, "train_loss": float(np.mean(losses)),
               **scores, "lr": schedule.get_last_lr()[0], "seconds": time.perf_counter() - started}  # fmt: skip
        write_whole(out / WEIGHTS, lambda path: save_file(model.state_dict(), path))
        state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "schedule": schedule.state_dict(),
                 "epoch": epoch}  # fmt: skip
        write_whole(checkpoint, functools.partial(torch.save, state))
        _append_metrics(out / "metrics.csv", row)
        refined = (f", refined median {scores['val_median_m']:.2f} m {scores['val_median_deg']:.2f} deg"
                   if "val_median_m" in scores else "")  # fmt: skip
        log.info("train: epoch %d/%d: loss %.3f, validation loss %.3f, within 5 m and 22.5 deg %.0f%%%s, %.0f s",
                 epoch + 1, conf.epochs, row["train_loss"], scores["val_loss"], 100 * scores["val_within_5m"], refined,
                 row["seconds"])  # fmt: skip
    _plot_curves(out)
    return out / WEIGHTS


@torch.no_grad()
def evaluate(model: Retriever | FineMatcher, samples: Sequence[Sample], conf: TrainConfig,
             rng: np.random.Generator) -> dict[str, float]:  # fmt: skip
    """In evaluation mode: ``val_loss`` (mean loss, the fine matcher's refinement started as in training,
    drawn from ``rng``), ``val_within_5m`` (the share of samples whose dense best lies within 5 m and
    22.5 deg) and for the fine matcher ``val_median_m`` and ``val_median_deg`` (its refined poses' median
    errors, started from its dense best)."""
    model.eval()
    losses: list[float] = []
    hits: list[bool] = []
    metres: list[np.ndarray] = []
    degrees: list[np.ndarray] = []
    for start in range(0, len(samples), conf.batch_size):
        batch = batch_tensors(samples[start : start + conf.batch_size], conf.device)
        if isinstance(model, FineMatcher):
            batch["start"] = start_poses(batch, conf, rng)
        loss, logits = loss_of(model, batch, conf)
        losses.append(loss.item() * len(batch["bev"]))
        hits.extend(within(logits, batch, conf.model.feature_resolution_m))
        if isinstance(model, FineMatcher):
            error_m, error_deg = _refined_errors(model, batch, conf)
            metres.append(error_m)
            degrees.append(error_deg)
    model.train()
    scores = {"val_loss": float(np.sum(losses) / max(len(samples), 1)),
              "val_within_5m": float(np.mean(hits)) if hits else 0.0}  # fmt: skip
    if metres:
        scores["val_median_m"] = float(np.median(np.concatenate(metres)))
        scores["val_median_deg"] = float(np.median(np.concatenate(degrees)))
    return scores


def _refined_errors(
    model: FineMatcher, batch: dict[str, torch.Tensor], conf: TrainConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and heading (deg) errors ``(B,)`` of the fine matcher's refined poses, started from its
    dense best where the crop holds satellite data."""
    bev_features = model.dense.bev_features(batch["bev"], batch["bev_valid"])
    features = model.dense.satellite_encoder(batch["satellite"])
    spectra = SatelliteSpectra.of(features, template_radius(conf.model))
    allowed = F.avg_pool2d(batch["satellite_valid"][:, None].float(), 4) > 0.5
    logits = model.dense_logits(bev_features, spectra)
    _, pose = model.match(logits, allowed, bev_features, features)
    truth = torch.stack([batch["col_feature"], batch["row_feature"], batch["heading_deg"]], -1)
    error = (pose - truth).cpu().numpy()
    metres = np.hypot(error[:, 0], error[:, 1]) * conf.model.feature_resolution_m
    return metres, np.abs(angle_diff_deg(error[:, 2], 0.0))


def _append_metrics(path: Path, row: dict) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRICS)
        if new:
            writer.writeheader()
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def _plot_curves(out: Path) -> None:
    """``curves.png``: the losses and the validation share per epoch (skipped without matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.info("train: no matplotlib (satsfm[report]): curves.png not drawn")
        return
    with (out / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    epochs = [int(r["epoch"]) for r in rows]
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.5))
    left.plot(epochs, [float(r["train_loss"]) for r in rows], label="training")
    left.plot(epochs, [float(r["val_loss"]) for r in rows], label="validation")
    left.set(xlabel="epoch", ylabel="NLL of the true placement")
    left.legend()
    right.plot(epochs, [100 * float(r["val_within_5m"]) for r in rows])
    right.set(xlabel="epoch", ylabel="validation within 5 m, 22.5 deg (%)", ylim=(0, 100))
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=100)
    plt.close(fig)
