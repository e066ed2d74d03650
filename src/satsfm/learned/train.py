"""``satsfm train retrieval``: the dense retriever trained on posed sites (their ``reference/`` the labels).

Writes into the run folder ``RUN/``: ``config.json`` (the resolved settings and the sites of each split),
``model.safetensors`` (the weights after the last finished epoch), ``checkpoint.pt`` (those weights, the
optimizer, the schedule and the epoch, for ``--resume``; each file written whole or not at all),
``metrics.csv`` (per epoch: training loss, validation loss and the share of validation samples whose best
placement lies within 5 m and 22.5 deg of the truth) and ``curves.png``. Validation holds whole sites.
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
from safetensors.torch import save_file
from tqdm import tqdm

from satsfm.errors import SatsfmError
from satsfm.io.atomic import write_whole
from satsfm.io.jsonfile import read_json_object, write_json
from satsfm.learned.config import TrainConfig
from satsfm.learned.model import Retriever, best_placement, nll_loss
from satsfm.learned.samples import Sample, TrainingSite

log = logging.getLogger(__name__)

METRICS = ("epoch", "steps", "train_loss", "val_loss", "val_within_5m", "lr", "seconds")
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


def loss_of(model: Retriever, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """The batch's mean NLL and its logits."""
    logits = model(batch["bev"], batch["bev_valid"], batch["satellite"])
    loss = nll_loss(logits, batch["satellite_valid"], batch["col_feature"], batch["row_feature"], batch["heading_deg"])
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


def train_retrieval(site_dirs: Sequence[str | Path], out: str | Path, conf: TrainConfig, resume: bool = False) -> Path:
    """Train (or with ``resume`` go on training) into ``out``; returns the weights' path."""
    _check_device(conf.device)
    torch.set_num_threads(conf.threads)
    out = Path(out)
    sites = [TrainingSite(d, conf.model, conf.max_images_per_site) for d in site_dirs]
    train_sites, val_sites = split_sites(sites, conf)
    record = {"train": asdict(conf), "train_sites": [str(s.area.site_root) for s in train_sites],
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
    model = Retriever(conf.model).to(conf.device)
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
            loss, _ = loss_of(model, batch_tensors(samples, conf.device))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            losses.append(loss.item())
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}")
        val_loss, val_within = evaluate(model, val_samples, conf)
        row = {"epoch": epoch + 1, "steps": (epoch + 1) * steps_per_epoch, "train_loss": float(np.mean(losses)),
               "val_loss": val_loss, "val_within_5m": val_within, "lr": schedule.get_last_lr()[0],
               "seconds": time.perf_counter() - started}  # fmt: skip
        write_whole(out / WEIGHTS, lambda path: save_file(model.state_dict(), path))
        state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "schedule": schedule.state_dict(),
                 "epoch": epoch}  # fmt: skip
        write_whole(checkpoint, functools.partial(torch.save, state))
        _append_metrics(out / "metrics.csv", row)
        log.info("train: epoch %d/%d: loss %.3f, validation loss %.3f, within 5 m and 22.5 deg %.0f%%, %.0f s",
                 epoch + 1, conf.epochs, row["train_loss"], val_loss, 100 * val_within, row["seconds"])  # fmt: skip
    _plot_curves(out)
    return out / WEIGHTS


@torch.no_grad()
def evaluate(model: Retriever, samples: Sequence[Sample], conf: TrainConfig) -> tuple[float, float]:
    """Mean NLL and the share of samples placed within 5 m and 22.5 deg, in evaluation mode."""
    model.eval()
    losses: list[float] = []
    hits: list[bool] = []
    for start in range(0, len(samples), conf.batch_size):
        batch = batch_tensors(samples[start : start + conf.batch_size], conf.device)
        loss, logits = loss_of(model, batch)
        losses.append(loss.item() * len(batch["bev"]))
        hits.extend(within(logits, batch, conf.model.feature_resolution_m))
    model.train()
    return float(np.sum(losses) / max(len(samples), 1)), float(np.mean(hits)) if hits else 0.0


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
